# What every SfM part shares: the camera model and the features / matches files.
if(TARGET citymesh_api)
  add_citymesh_library(citymesh_sfm_model
    SOURCES camera.cc features_io.cc matches_io.cc
    DEPS citymesh_api citymesh_worker_core absl::status absl::statusor absl::strings Eigen3::Eigen
         nlohmann_json::nlohmann_json)
  add_citymesh_test(sfm model SOURCES model_test.cc DEPS citymesh_sfm_model)
endif()
