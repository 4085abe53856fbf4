name: workbench-muscles
display_name: Workbench muscles
contributions:
  commands:
    - id: workbench-muscles.muscles_widget
      title: Muscles (topological model)
      python_name: workbench_muscles.napari:MusclesWidget
  widgets:
    - command: workbench-muscles.muscles_widget
      display_name: Muscles
