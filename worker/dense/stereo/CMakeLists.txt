# The dense stage's library (DESIGN.md §3, issue 5 item 1): semi-global matching, rectification
# for arbitrary poses, neighbour views, depth + σ maps, and the depth-map files the fuse stage
# reads. The Middlebury benchmark (tests/bench/dense/) is built here too, because it needs only
# this library.
if(TARGET citymesh_sfm_adjust)
  citymesh_require_opencv()
  add_citymesh_library(citymesh_dense_stereo
    SOURCES sgm.cc rectify.cc sweep.cc depth_map.cc dense.cc
    DEPS citymesh_sfm_model citymesh_sfm_adjust citymesh_api citymesh_worker_core absl::status
         absl::statusor absl::strings Eigen3::Eigen nlohmann_json::nlohmann_json opencv_core
    PRIVATE_DEPS opencv_imgproc opencv_imgcodecs opencv_calib3d TBB::tbb)
  target_include_directories(citymesh_dense_stereo SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
  # The cost and path loops are the stage's hot spot; -O3 lets GCC vectorise them over the
  # disparities (RelWithDebInfo's -O2 does not), about 3× faster.
  set_source_files_properties(sgm.cc sweep.cc PROPERTIES COMPILE_OPTIONS "-O3")

  foreach(name sgm rectify sweep depth_map dense)
    add_citymesh_test(dense ${name} SOURCES ${name}_test.cc TIMEOUT 120
      DEPS citymesh_dense_stereo opencv_core opencv_imgproc opencv_imgcodecs)
  endforeach()

  # Middlebury Aloe: our SGM against OpenCV's StereoSGBM in one run (tests/bench/dense/).
  set(bench_dir ${PROJECT_SOURCE_DIR}/tests/bench/dense)
  add_citymesh_library(citymesh_bench_dense_lib
    SOURCES ${bench_dir}/middlebury.cc
    DEPS citymesh_dense_stereo nlohmann_json::nlohmann_json absl::status absl::statusor
    PRIVATE_DEPS opencv_imgproc opencv_imgcodecs opencv_calib3d)
  add_citymesh_executable(citymesh-bench-dense
    SOURCES ${bench_dir}/bench_dense.cc DEPS citymesh_bench_dense_lib CLI11::CLI11 opencv_imgcodecs)
  add_citymesh_test(dense middlebury SOURCES ${bench_dir}/middlebury_test.cc TIMEOUT 180
    DEPS citymesh_bench_dense_lib)
endif()

# The dense stage on a simulated block, scored against its true mesh (tests/bench/dense/). Needs
# the evaluate stage's mesh distances, which exist when the dense cloud library does.
if(TARGET citymesh_dense_stereo AND TARGET citymesh_dense_cloud)
  add_citymesh_executable(citymesh-bench-dense-block
    SOURCES ${PROJECT_SOURCE_DIR}/tests/bench/dense/block_bench.cc
    DEPS citymesh_dense_stereo citymesh_evaluate_surface citymesh_dense_cloud CLI11::CLI11)
endif()
