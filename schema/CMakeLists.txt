# citymesh_schema: the SQLite migrations of the store, embedded so the server needs no data files.
# Add a migration by adding NNNN_name.sql here; never edit a migration that has been released.
set(CITYMESH_MIGRATIONS
  0001_initial.sql
  0002_token_labels.sql
  0003_upload_header_sha.sql)

add_citymesh_library(citymesh_schema
  SOURCES migrations.cc
  DEPS absl::status absl::statusor absl::strings SQLite::SQLite3)
# Same generator as citymesh_embed_files(), but VERBATIM: the helper passes the file list
# unquoted to the shell, which splits it at the ';' between files.
set(CITYMESH_MIGRATIONS_ABS)
foreach(f ${CITYMESH_MIGRATIONS})
  list(APPEND CITYMESH_MIGRATIONS_ABS ${CMAKE_CURRENT_SOURCE_DIR}/${f})
endforeach()
set(CITYMESH_MIGRATIONS_OUT ${PROJECT_BINARY_DIR}/generated/citymesh_schema_embedded.cc)
add_custom_command(OUTPUT ${CITYMESH_MIGRATIONS_OUT}
  COMMAND ${CMAKE_COMMAND} -DOUT=${CITYMESH_MIGRATIONS_OUT}
          -DFUNCTION=citymesh::schema::internal::EmbeddedMigrationFiles
          -DHEADER=schema/embedded_migrations.h -DBASE_DIR=${CMAKE_CURRENT_SOURCE_DIR}
          "-DFILES=${CITYMESH_MIGRATIONS_ABS}" -P ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
  DEPENDS ${CITYMESH_MIGRATIONS_ABS} ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
  COMMENT "Embedding the SQLite migrations"
  VERBATIM)
target_sources(citymesh_schema PRIVATE ${CITYMESH_MIGRATIONS_OUT})

add_citymesh_test(schema migrations SOURCES migrations_test.cc DEPS citymesh_schema)
