# citymesh-worker and the stage libraries (DESIGN.md §2-3), one library per folder.
add_subdirectory(core)
