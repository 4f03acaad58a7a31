# The evaluate stage's measurements (DESIGN.md §3): pose error against truth so far.
add_citymesh_library(citymesh_evaluate
  SOURCES pose_error.cc
  DEPS absl::status absl::statusor Eigen3::Eigen nlohmann_json::nlohmann_json)
add_citymesh_test(evaluate pose_error SOURCES pose_error_test.cc DEPS citymesh_evaluate)
