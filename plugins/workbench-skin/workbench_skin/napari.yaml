name: workbench-skin
display_name: Workbench skin
contributions:
  commands:
    - id: workbench-skin.skin_widget
      title: Skin (outer and inner surfaces, thickness map)
      python_name: workbench_skin.napari:SkinWidget
  widgets:
    - command: workbench-skin.skin_widget
      display_name: Skin
