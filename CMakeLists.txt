cmake_minimum_required(VERSION 3.25)
# C is enabled because PCL's CMake config on Debian 12 looks for MPI's C component.
project(citymesh VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(CITYMESH_WERROR "Treat warnings in citymesh's own code as errors" ON)
option(CITYMESH_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)

# Every binary (tools and tests) lands in build/bin so scripts and tests find each other.
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

# Every test links its libraries statically, so debug info is most of a build's size (3.4 GB of
# build/bin, 6.8 GB under ASan): compressed at link time it takes about a third, and CI, which
# builds both trees on one disk, no longer runs out of space. Link-only, so ccache still hits.
include(CheckLinkerFlag)
check_linker_flag(CXX "-Wl,--compress-debug-sections=zlib" CITYMESH_LINKER_COMPRESSES_DEBUG)
if(CITYMESH_LINKER_COMPRESSES_DEBUG)
  add_link_options(-Wl,--compress-debug-sections=zlib)
endif()

list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
include(CitymeshCcache)
include(CitymeshDependencies)
include(CitymeshHelpers)
include(CitymeshSanitizers)

enable_testing()

# One folder per part of the architecture (DESIGN.md §2); a folder joins the build as soon as it
# has a CMakeLists.txt, so parts can land one at a time.
foreach(dir api schema server worker cli tests)
  if(EXISTS ${PROJECT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
