# The fuse stage: depth maps → one filtered cloud (dense.ply).
if(TARGET citymesh_dense_cloud)
  add_citymesh_library(citymesh_dense_fuse
    SOURCES fuse.cc
    DEPS citymesh_dense_cloud citymesh_worker_core citymesh_api absl::status absl::statusor
         absl::strings Eigen3::Eigen nlohmann_json::nlohmann_json
    PRIVATE_DEPS TBB::tbb)
  add_citymesh_test(dense fuse SOURCES fuse_test.cc DEPS citymesh_dense_fuse TIMEOUT 120)
endif()
