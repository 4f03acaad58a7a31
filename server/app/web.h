// What a browser or an SDI portal sees without a token: the web console (static files bundled
// from server/web/ at build time), the OGC API landing page at `/` (JSON, or the console's HTML
// by content negotiation), `/conformance` and `/api` (the OpenAPI document). Also the mapping of
// the stable result URLs `/jobs/{id}/results/<file>` onto artifact names.
#pragma once

#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/http/message.h"

namespace citymesh::server {

// The folder of the built console (index.html, app.js, draco/, openapi.yaml): `configured` when
// not empty, else $CITYMESH_WEB_DIR, else <dir of the executable>/../web (a build tree:
// build/bin/../web), else <dir of the executable>/../share/citymesh/web (an install). The first
// that holds index.html; empty when none does (the console then answers 503 naming the fix).
std::filesystem::path FindWebDir(const std::string& configured);

// The OGC API - Processes conformance classes the server implements (`/conformance`).
std::vector<std::string> ConformanceClasses();

// Whether `/` should answer the console's HTML rather than the landing JSON: ?f=html|json wins,
// then an Accept header naming text/html before (or without) application/json.
bool WantsHtml(const Request& request, const std::map<std::string, std::string>& query);

// Answers the unauthenticated web paths: GET/HEAD `/`, `/conformance`, `/api`, `/console/...`.
// nullopt: `path` is not one of them (the router goes on).
std::optional<absl::StatusOr<Response>> ServeWeb(const Request& request, const std::string& path,
                                                 const std::map<std::string, std::string>& query,
                                                 const std::filesystem::path& web_dir);

// The artifact names that `/jobs/{id}/results/<rest>` may mean, in order: the 3D Tiles files
// (`tileset.json`, `<level>/<x>_<y>.glb`) live under `tiles/`, so the tileset's relative tile
// URIs resolve under the same stable prefix; everything else (`model.glb`, `cmd.glb`,
// `report.html`, ...) is the artifact of that name.
std::vector<std::string> ResultArtifactCandidates(const std::string& rest);

}  // namespace citymesh::server
