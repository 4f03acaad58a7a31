# Finds the Debian-packaged dependencies (deploy/install-deps.sh installs them all).
# Light libraries are found here for everyone; heavy ones (PCL, CGAL, Ceres, Draco, PROJ) are
# found by the folders that use them, through the citymesh_require_* macros below, so that a part
# of the tree that does not need them does not pay for them.
find_package(Threads REQUIRED)
find_package(absl REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
find_package(Boost 1.74 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(LibArchive REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(TBB REQUIRED)
find_package(GTest REQUIRED)

# valijson is header-only; Debian ships no CMake config for it.
find_path(VALIJSON_INCLUDE_DIR valijson/validator.hpp REQUIRED)
add_library(citymesh_valijson INTERFACE)
target_include_directories(citymesh_valijson SYSTEM INTERFACE ${VALIJSON_INCLUDE_DIR})

macro(citymesh_require_opencv)
  if(NOT OpenCV_FOUND)
    find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d)
  endif()
endmacro()

macro(citymesh_require_embree)
  if(NOT embree_FOUND)
    find_package(embree 3 REQUIRED)
  endif()
endmacro()

macro(citymesh_require_ceres)
  if(NOT Ceres_FOUND)
    find_package(Ceres REQUIRED)
  endif()
endmacro()

macro(citymesh_require_pcl)
  if(NOT PCL_FOUND)
    find_package(MPI COMPONENTS C)  # Debian 12 PCL config needs this first
    find_package(PCL 1.13 REQUIRED COMPONENTS common io kdtree search features filters surface segmentation sample_consensus)
  endif()
endmacro()

macro(citymesh_require_cgal)
  if(NOT CGAL_FOUND)
    find_package(CGAL REQUIRED)
  endif()
endmacro()

macro(citymesh_require_draco)
  if(NOT draco_FOUND)
    find_package(draco REQUIRED)
  endif()
endmacro()

macro(citymesh_require_proj)
  if(NOT PROJ_FOUND)
    find_package(PROJ REQUIRED CONFIG)
  endif()
endmacro()
