# Structure from motion (DESIGN.md §3, stages features, match, sfm), one library per sub-folder:
#   model/     camera model (projection, distortion), features and matches data and their files
#   features/  SIFT / RootSIFT per image outside the masks                (stage features)
#   matching/  pair selection from the initial EO, intra-platform matching (stage match)
#   cross/     aerial↔terrestrial matching guided by the aerial surface    (stage sfm)
#   adjust/    tracks, triangulation, Ceres bundle adjustment, georeferencing, COLMAP model
#   reconstruct/ the sfm stage: separate, cross-platform and joint adjustment, georeferencing
add_subdirectory(model)
foreach(part features matching cross adjust reconstruct)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
