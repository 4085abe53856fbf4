name: anatomy-workbench
display_name: Anatomy workbench
contributions:
  commands:
    - id: anatomy-workbench.read_volume
      title: Open a volume, DICOM series or slice folder
      python_name: workbench.napari.plugin:get_volume_reader
    - id: anatomy-workbench.read_mesh
      title: Open a surface mesh (mm)
      python_name: workbench.napari.plugin:get_mesh_reader
    - id: anatomy-workbench.read_contours
      title: Open a workbench contour document
      python_name: workbench.napari.plugin:get_contour_reader
    - id: anatomy-workbench.write_contours
      title: Save Shapes as a workbench contour document
      python_name: workbench.napari.plugin:write_contours
    - id: anatomy-workbench.write_labels
      title: Save a label volume with its geometry
      python_name: workbench.napari.plugin:write_label_volume
    - id: anatomy-workbench.sample_forearm
      title: Forearm phantom (CT)
      python_name: workbench.napari.plugin:sample_forearm_ct
    - id: anatomy-workbench.sample_forearm_cryo
      title: Forearm phantom (cryosections)
      python_name: workbench.napari.plugin:sample_forearm_cryo
    - id: anatomy-workbench.labelling_widget
      title: Labelling
      python_name: workbench.napari.widget:LabellingWidget
  readers:
    - command: anatomy-workbench.read_volume
      filename_patterns: ["*.nii", "*.nii.gz", "*.mha", "*.mhd", "*.nrrd", "*.nhdr", "*.tif", "*.tiff"]
      accepts_directories: true
    - command: anatomy-workbench.read_mesh
      filename_patterns: ["*.ply", "*.stl", "*.obj", "*.off"]
      accepts_directories: false
    - command: anatomy-workbench.read_contours
      filename_patterns: ["*.json"]
      accepts_directories: false
  writers:
    - command: anatomy-workbench.write_contours
      layer_types: ["shapes+"]
      filename_extensions: [".json"]
      display_name: workbench contours
    - command: anatomy-workbench.write_labels
      layer_types: ["labels"]
      filename_extensions: [".nii.gz", ".nii", ".mha", ".nrrd"]
      display_name: label volume
  sample_data:
    - key: forearm
      display_name: Forearm phantom (CT)
      command: anatomy-workbench.sample_forearm
    - key: forearm_cryo
      display_name: Forearm phantom (cryosections)
      command: anatomy-workbench.sample_forearm_cryo
  widgets:
    - command: anatomy-workbench.labelling_widget
      display_name: Labelling
