# The dense cloud and the triangle mesh with their PLY files (read by fuse, mesh, texture,
# evaluate).
if(TARGET citymesh_api)
  add_citymesh_library(citymesh_dense_cloud
    SOURCES ply.cc cloud.cc point_index.cc
    DEPS citymesh_api absl::status absl::statusor absl::strings Eigen3::Eigen)
  add_citymesh_test(dense cloud SOURCES cloud_test.cc DEPS citymesh_dense_cloud)
endif()
