# Benchmark helpers (the benchmarks themselves are scripts run by `make bench`, tests/bench/run.sh).
if(TARGET citymesh_evaluate AND TARGET citymesh_api)
  add_citymesh_executable(citymesh-sfm-score
    SOURCES sfm_score.cc DEPS citymesh_evaluate citymesh_api CLI11::CLI11)
endif()
if(TARGET citymesh_sfm_adjust)
  # Error of the aerial ↔ terrestrial links an sfm run kept, against the true cameras.
  add_citymesh_executable(citymesh-sfm-link-audit
    SOURCES sfm_link_audit.cc DEPS citymesh_sfm_adjust citymesh_sfm_model citymesh_api CLI11::CLI11)
endif()
if(TARGET citymesh_evaluate_report)
  citymesh_require_opencv()
  add_citymesh_executable(citymesh-dense-score
    SOURCES dense_score.cc
    DEPS citymesh_evaluate_report citymesh_evaluate_surface citymesh_dense_cloud citymesh_sfm_model
         citymesh_api CLI11::CLI11 opencv_imgcodecs)
  target_include_directories(citymesh-dense-score SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
if(TARGET citymesh_texture)
  citymesh_require_opencv()
  add_citymesh_executable(citymesh-texture-score
    SOURCES texture_score.cc
    DEPS citymesh_texture citymesh_dense_cloud citymesh_sfm_model nlohmann_json::nlohmann_json
         CLI11::CLI11 opencv_core opencv_imgproc opencv_imgcodecs)
  target_include_directories(citymesh-texture-score SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
if(TARGET citymesh_preprocess AND TARGET citymesh_texture)
  citymesh_require_opencv()
  # Observability of the true façades: Embree rays against truth/mesh.ply (texture::Visibility).
  add_citymesh_executable(citymesh-preprocess-score
    SOURCES preprocess_score.cc
    DEPS citymesh_texture citymesh_dense_cloud nlohmann_json::nlohmann_json CLI11::CLI11
         Eigen3::Eigen opencv_core opencv_imgcodecs)
  target_include_directories(citymesh-preprocess-score SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
