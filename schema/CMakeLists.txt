# citymesh_schema: the SQLite migrations of the store, embedded so the server needs no data files.
# Add a migration by adding NNNN_name.sql here; never edit a migration that has been released.
set(CITYMESH_MIGRATIONS
  0001_initial.sql
  0002_token_labels.sql
  0003_upload_header_sha.sql
  0004_comparisons.sql)

add_citymesh_library(citymesh_schema
  SOURCES migrations.cc
  DEPS absl::status absl::statusor absl::strings SQLite::SQLite3)
citymesh_embed_files(citymesh_schema
  FUNCTION citymesh::schema::internal::EmbeddedMigrationFiles
  HEADER schema/embedded_migrations.h
  BASE_DIR ${CMAKE_CURRENT_SOURCE_DIR}
  FILES ${CITYMESH_MIGRATIONS})

add_citymesh_test(schema migrations SOURCES migrations_test.cc DEPS citymesh_schema)
