name: workbench-rigid-bodies
display_name: Workbench rigid bodies
contributions:
  commands:
    - id: workbench-rigid-bodies.rigid_bodies_widget
      title: Rigid bodies (cylinder fit, density or mass, inertia ellipsoids)
      python_name: workbench_rigid_bodies.napari:RigidBodiesWidget
  widgets:
    - command: workbench-rigid-bodies.rigid_bodies_widget
      display_name: Rigid bodies
