// Internal: defined in the file citymesh_embed_files() generates from schema/NNNN_name.sql.
// Use schema/migrations.h instead.
#pragma once

#include <string_view>
#include <utility>
#include <vector>

namespace citymesh::schema::internal {

// (file name, SQL text) in the order CMakeLists.txt lists the files.
const std::vector<std::pair<std::string_view, std::string_view>>& EmbeddedMigrationFiles();

}  // namespace citymesh::schema::internal
