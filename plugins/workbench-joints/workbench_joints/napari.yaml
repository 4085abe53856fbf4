name: workbench-joints
display_name: Workbench joints
contributions:
  commands:
    - id: workbench-joints.joints_widget
      title: Joints (topological model)
      python_name: workbench_joints.napari:JointsWidget
  widgets:
    - command: workbench-joints.joints_widget
      display_name: Joints
