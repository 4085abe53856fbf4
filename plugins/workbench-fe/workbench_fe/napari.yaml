name: workbench-fe
display_name: Workbench finite elements
contributions:
  commands:
    - id: workbench-fe.get_reader
      title: Read finite-element meshes and run steps (.vtu)
      python_name: workbench_fe.napari:get_reader
  readers:
    - command: workbench-fe.get_reader
      filename_patterns: ["*.vtu"]
      accepts_directories: false
