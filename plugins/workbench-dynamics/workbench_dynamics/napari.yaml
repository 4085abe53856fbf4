name: workbench-dynamics
display_name: Workbench dynamics
contributions:
  commands:
    - id: workbench-dynamics.dynamics_widget
      title: Dynamics (play a motion, torques, ST gap, line forces)
      python_name: workbench_dynamics.napari:DynamicsWidget
  widgets:
    - command: workbench-dynamics.dynamics_widget
      display_name: Dynamics
