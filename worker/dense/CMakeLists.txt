# Dense reconstruction (DESIGN.md §3, stages dense and fuse), one library per sub-folder:
#   cloud/   the dense point cloud (position, normal, colour, platform, σ) and its PLY file
#   stereo/  per reference view: neighbour views, rectification, semi-global matching, depth + σ
#            maps (stage dense)
#   fuse/    depth maps → one filtered cloud: multi-view consistency, the paper's aerial vs
#            terrestrial cross-checks, redundancy removal, outlier removal (stage fuse)
foreach(part cloud stereo fuse)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
