#include "server/app/web.h"

#include <cstdlib>
#include <system_error>

#include "absl/strings/ascii.h"
#include "nlohmann/json.hpp"
#include "server/store/blob.h"
#include "server/store/strings.h"

namespace citymesh::server {
namespace fs = std::filesystem;

namespace {

bool HasIndex(const fs::path& dir) {
  std::error_code ec;
  return !dir.empty() && fs::is_regular_file(dir / "index.html", ec);
}

// Media types of the console's own files. `.wasm` must be application/wasm: browsers refuse to
// stream-compile the Draco decoder otherwise.
std::string StaticMediaType(const std::string& name) {
  auto ends = [&](const char* ext) { return name.ends_with(ext); };
  if (ends(".html")) return "text/html; charset=utf-8";
  if (ends(".js") || ends(".mjs")) return "text/javascript; charset=utf-8";
  if (ends(".css")) return "text/css; charset=utf-8";
  if (ends(".wasm")) return "application/wasm";
  if (ends(".json") || ends(".map")) return "application/json";
  if (ends(".svg")) return "image/svg+xml";
  if (ends(".png")) return "image/png";
  if (ends(".yaml")) return "application/vnd.oai.openapi;version=3.1";
  return "application/octet-stream";
}

absl::Status NotBuilt() {
  return HttpError(503, "console-not-built",
                   "the web console is not built: run `npm ci` in server/web (deploy/"
                   "install-deps.sh does) and build the citymesh_web target, or set "
                   "CITYMESH_WEB_DIR",
                   "");
}

absl::StatusOr<Response> StaticFile(const Request& request, const fs::path& web_dir,
                                    const std::string& relative) {
  if (web_dir.empty()) return NotBuilt();
  if (absl::Status safe = CheckSafeRelativePath(relative); !safe.ok()) {
    return HttpError(400, "invalid-path", Cat("console file: ", safe.message()), relative);
  }
  fs::path file = web_dir / relative;
  std::error_code ec;
  if (!fs::is_regular_file(file, ec)) {
    return HttpError(404, "not-found", Cat("no console file ", relative), "");
  }
  uint64_t size = fs::file_size(file, ec);
  if (ec) return HttpError(404, "not-found", Cat("no console file ", relative), "");
  auto mtime = fs::last_write_time(file, ec).time_since_epoch().count();
  // The bundle is rebuilt in place: size + mtime changes whenever its bytes do.
  std::string etag = Cat("\"", size, "-", static_cast<uint64_t>(mtime), "\"");
  Response response;
  response.content_type = StaticMediaType(relative);
  response.Header("ETag", etag);
  response.Header("Cache-Control", "no-cache");
  response.Header("X-Content-Type-Options", "nosniff");
  if (relative.ends_with(".html")) {
    // The console talks only to its own origin; nothing is fetched from elsewhere (no CDN).
    response.Header("Content-Security-Policy",
                    "default-src 'self'; img-src 'self' data: blob:; style-src 'self' "
                    "'unsafe-inline'; script-src 'self' 'wasm-unsafe-eval'; worker-src 'self' "
                    "blob:; connect-src 'self' data: blob:; frame-ancestors 'self'");
  }
  if (request.Header("if-none-match") == etag) {
    response.status = 304;
    response.content_type.clear();
    return response;
  }
  response.file = FileBody{file, 0, size};
  return response;
}

nlohmann::json Link(const std::string& href, const std::string& rel, const std::string& type,
                    const std::string& title) {
  return {{"href", href}, {"rel", rel}, {"type", type}, {"title", title}};
}

Response WithCors(Response response) {
  response.Header("Access-Control-Allow-Origin", "*");
  return response;
}

}  // namespace

fs::path FindWebDir(const std::string& configured) {
  if (!configured.empty()) return HasIndex(configured) ? fs::path(configured) : fs::path();
  if (const char* env = std::getenv("CITYMESH_WEB_DIR"); env != nullptr && *env != '\0') {
    return HasIndex(env) ? fs::path(env) : fs::path();
  }
  std::error_code ec;
  fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (ec) return {};
  for (const fs::path& candidate :
       {self.parent_path().parent_path() / "web",
        self.parent_path().parent_path() / "share" / "citymesh" / "web"}) {
    if (HasIndex(candidate)) return candidate;
  }
  return {};
}

std::vector<std::string> ConformanceClasses() {
  return {"http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/core",
          "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/json",
          "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/ogc-process-description",
          "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/job-list",
          "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/dismiss"};
}

bool WantsHtml(const Request& request, const std::map<std::string, std::string>& query) {
  if (auto f = query.find("f"); f != query.end()) return f->second == "html";
  std::string accept = absl::AsciiStrToLower(request.Header("accept"));
  size_t html = accept.find("text/html");
  if (html == std::string::npos) return false;
  size_t json = accept.find("application/json");
  // Browsers list text/html first; API clients send application/json or */*. The order of the
  // two is the preference (q-values are not weighed: no client we know of reorders them).
  return json == std::string::npos || html < json;
}

std::optional<absl::StatusOr<Response>> ServeWeb(const Request& request, const std::string& path,
                                                 const std::map<std::string, std::string>& query,
                                                 const fs::path& web_dir) {
  const bool is_web = path == "/" || path == "/conformance" || path == "/api" ||
                      path == "/console" || path.starts_with("/console/");
  if (!is_web) return std::nullopt;
  if (request.method != "GET" && request.method != "HEAD") {
    return HttpError(405, "method-not-allowed", Cat(request.method, " is not allowed on ", path),
                     "");
  }
  if (path == "/") {
    if (WantsHtml(request, query)) {
      auto page = StaticFile(request, web_dir, "index.html");
      if (page.ok()) page->Header("Vary", "Accept");
      return page;
    }
    nlohmann::json landing = {
        {"title", "citymesh reconstruction service"},
        {"description",
         "Seamless, georeferenced, textured 3D city meshes from aerial, MMS and backpack "
         "images (OGC API - Processes)."},
        {"links",
         {Link("/", "self", "application/json", "this document"),
          Link("/?f=html", "alternate", "text/html", "the web console"),
          Link("/api", "service-desc", "application/vnd.oai.openapi;version=3.1",
               "the API definition (OpenAPI 3.1)"),
          Link("/conformance", "http://www.opengis.net/def/rel/ogc/1.0/conformance",
               "application/json", "OGC API conformance classes implemented by this server"),
          Link("/processes", "http://www.opengis.net/def/rel/ogc/1.0/processes", "application/json",
               "the processes (needs a token)"),
          Link("/jobs", "http://www.opengis.net/def/rel/ogc/1.0/job-list", "application/json",
               "the jobs (needs a token)")}}};
    Response response = WithCors(JsonResponse(200, landing));
    response.Header("Vary", "Accept");
    return response;
  }
  if (path == "/conformance") {
    return WithCors(JsonResponse(200, {{"conformsTo", ConformanceClasses()}}));
  }
  if (path == "/api") {
    auto spec = StaticFile(request, web_dir, "openapi.yaml");
    if (spec.ok()) *spec = WithCors(std::move(*spec));
    return spec;
  }
  if (path == "/console" || path == "/console/") return StaticFile(request, web_dir, "index.html");
  auto decoded = PercentDecode(path.substr(std::string("/console/").size()));
  if (!decoded) return HttpError(400, "invalid-path", "malformed %-escape in the console path", "");
  return StaticFile(request, web_dir, *decoded);
}

std::vector<std::string> ResultArtifactCandidates(const std::string& rest) {
  return {"tiles/" + rest, rest};
}

}  // namespace citymesh::server
