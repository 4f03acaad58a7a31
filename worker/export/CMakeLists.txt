# The export stage (DESIGN.md §3): model.glb (glTF 2.0 + KHR_draco_mesh_compression, written by
# Draco's GltfEncoder), tiles/tileset.json (3D Tiles 1.1, ECEF root transform from PROJ) and
# model.obj + model.mtl. Draco is confined to glb.cc, PROJ to georef.cc.
if(TARGET citymesh_dense_cloud)
  citymesh_require_draco()
  citymesh_require_proj()
  add_citymesh_library(citymesh_export
    SOURCES export.cc glb.cc georef.cc tiles.cc obj.cc
    DEPS citymesh_dense_cloud citymesh_worker_core absl::status absl::statusor
         nlohmann_json::nlohmann_json Eigen3::Eigen
    PRIVATE_DEPS draco::draco PROJ::proj absl::strings)

  citymesh_require_opencv()
  add_citymesh_test(export glb SOURCES glb_test.cc TIMEOUT 120
    DEPS citymesh_export opencv_core opencv_imgcodecs)
  add_citymesh_test(export georef SOURCES georef_test.cc TIMEOUT 120
    DEPS citymesh_export PROJ::proj)
  add_citymesh_test(export export SOURCES export_test.cc TIMEOUT 120
    DEPS citymesh_export opencv_core opencv_imgcodecs)
endif()
