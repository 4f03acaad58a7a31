# The evaluate stage's measurements (DESIGN.md §3): pose error against truth so far.
add_citymesh_library(citymesh_evaluate
  SOURCES pose_error.cc
  DEPS citymesh_api absl::status absl::statusor Eigen3::Eigen nlohmann_json::nlohmann_json)
add_citymesh_test(evaluate pose_error SOURCES pose_error_test.cc DEPS citymesh_evaluate)

# Point-to-mesh distances (CGAL AABB tree, TBB), their statistics and mesh area inside a box: the
# report's cloud-to-mesh figures and the mesh stage's tests. A library of its own so that
# citymesh_evaluate's users do not pay for CGAL.
if(TARGET citymesh_dense_cloud)
  citymesh_require_cgal()
  add_citymesh_library(citymesh_evaluate_surface
    SOURCES surface_distance.cc regions.cc
    DEPS citymesh_dense_cloud absl::status absl::statusor Eigen3::Eigen
         nlohmann_json::nlohmann_json citymesh_api
    PRIVATE_DEPS CGAL::CGAL TBB::tbb absl::strings)
  add_citymesh_test(evaluate surface_distance SOURCES surface_distance_test.cc TIMEOUT 120
    DEPS citymesh_evaluate_surface)
endif()

# The evaluate stage itself (evaluate.h): report.json, report.html (OpenCV plots), cmd.ply and
# cmd.glb, reference clouds (PLY, LAS), stage resources. No CGAL here: distances come from
# citymesh_evaluate_surface.
if(TARGET citymesh_evaluate_surface AND TARGET citymesh_sfm_model)
  citymesh_require_opencv()
  add_citymesh_library(citymesh_evaluate_report
    SOURCES evaluate.cc report_html.cc cmd_cloud.cc reference_cloud.cc stage_resources.cc
    DEPS citymesh_evaluate citymesh_evaluate_surface citymesh_dense_cloud citymesh_sfm_model
         citymesh_worker_core citymesh_api absl::status absl::statusor nlohmann_json::nlohmann_json
    PRIVATE_DEPS opencv_core opencv_imgproc opencv_imgcodecs absl::strings)
  target_include_directories(citymesh_evaluate_report SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  add_citymesh_test(evaluate report SOURCES evaluate_test.cc TIMEOUT 300
    DEPS citymesh_evaluate_report opencv_core opencv_imgcodecs)
  target_include_directories(evaluate_report_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  add_citymesh_test(evaluate cloudcompare SOURCES cloudcompare_test.cc TIMEOUT 300
    DEPS citymesh_evaluate_surface citymesh_dense_cloud)
endif()
