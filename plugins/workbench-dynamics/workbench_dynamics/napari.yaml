name: workbench-dynamics
display_name: Workbench dynamics
contributions:
  commands:
    - id: workbench-dynamics.dynamics_widget
      title: Dynamics (play a motion, torques, ST gap, line forces)
      python_name: workbench_dynamics.napari:DynamicsWidget
    - id: workbench-dynamics.reaching_widget
      title: Reaching (motion commands, sinus cones, animation export)
      python_name: workbench_dynamics.napari:ReachingWidget
  widgets:
    - command: workbench-dynamics.dynamics_widget
      display_name: Dynamics
    - command: workbench-dynamics.reaching_widget
      display_name: Reaching
