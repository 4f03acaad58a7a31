#include "worker/validate/validate.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <chrono>
#include <fstream>
#include <map>
#include <mutex>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "api/block.h"
#include "api/problem.h"
#include "api/schemas.h"
#include "api/sha256.h"

namespace citymesh::validate {
namespace fs = std::filesystem;

namespace {

// Debian's abseil uses its own string_view; conversions for the few std::string_views here.
absl::string_view AbslView(std::string_view text) { return {text.data(), text.size()}; }

class IssueList {
 public:
  IssueList(ValidateSummary& summary, int max_listed) : summary_(summary), max_(max_listed) {}
  void Error(std::string field, std::string message) {
    ++summary_.error_count;
    if (static_cast<int>(summary_.errors.size()) < max_) {
      summary_.errors.push_back({std::move(field), std::move(message)});
    }
  }
  void Warning(std::string field, std::string message) {
    ++summary_.warning_count;
    if (static_cast<int>(summary_.warnings.size()) < max_) {
      summary_.warnings.push_back({std::move(field), std::move(message)});
    }
  }

 private:
  ValidateSummary& summary_;
  int max_;
};

std::optional<std::string> ReadWholeFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return std::nullopt;
  std::string data;
  in.seekg(0, std::ios::end);
  std::streamoff size = in.tellg();
  if (size < 0) return std::nullopt;
  data.resize(static_cast<size_t>(size));
  in.seekg(0);
  in.read(data.data(), size);
  if (!in) return std::nullopt;
  return data;
}

bool IsJpeg(std::string_view data) {
  return data.size() >= 3 && static_cast<unsigned char>(data[0]) == 0xFF &&
         static_cast<unsigned char>(data[1]) == 0xD8 && static_cast<unsigned char>(data[2]) == 0xFF;
}

// libjpeg only warns about a truncated file and OpenCV then returns a grey-filled image, so a
// JPEG must end with its end-of-image marker (some writers pad a few bytes after it).
bool JpegHasEndMarker(std::string_view data) {
  size_t from = data.size() > 64 ? data.size() - 64 : 0;
  for (size_t i = data.size(); i-- > from + 1;) {
    if (static_cast<unsigned char>(data[i - 1]) == 0xFF &&
        static_cast<unsigned char>(data[i]) == 0xD9) {
      return true;
    }
  }
  return false;
}

// Decodes an image or mask; an empty Mat when the bytes are not a decodable image.
cv::Mat Decode(const std::string& data) {
  cv::Mat buffer(1, static_cast<int>(data.size()), CV_8UC1, const_cast<char*>(data.data()));
  return cv::imdecode(buffer, cv::IMREAD_UNCHANGED);
}

std::string SizeText(int width, int height) { return absl::StrCat(width, "x", height); }

std::string GcpRoleText(api::GcpRole role) {
  return role == api::GcpRole::kControl ? "control" : "check";
}

}  // namespace

absl::Status ValidateOptions::Check() const {
  if (min_control_observations < 0) {
    return absl::InvalidArgumentError("validate.min_control_observations must be >= 0");
  }
  if (max_listed_issues < 1) {
    return absl::InvalidArgumentError("validate.max_listed_issues must be >= 1");
  }
  return absl::OkStatus();
}

nlohmann::json ValidateSummary::ToJson() const {
  auto issues = [](const std::vector<ValidateIssue>& list) {
    nlohmann::json out = nlohmann::json::array();
    for (const ValidateIssue& issue : list) {
      out.push_back({{"field", issue.field}, {"message", issue.message}});
    }
    return out;
  };
  nlohmann::json json = {
      {"stage", "validate"},
      {"ok", ok()},
      {"block", block_name},
      {"crs", crs},
      {"sensors", sensors},
      {"images", images},
      {"masks", masks},
      {"gcps",
       {{"total", gcps},
        {"control", control_gcps},
        {"check", check_gcps},
        {"observations", gcp_observations}}},
      {"images_per_platform", images_per_platform},
      {"images_per_sensor", images_per_sensor},
      {"bytes_read", bytes_read},
      {"error_count", error_count},
      {"warning_count", warning_count},
      {"errors", issues(errors)},
      {"warnings", issues(warnings)},
      {"seconds", seconds},
  };
  json["reference"] = reference ? nlohmann::json{{"file", reference->file},
                                                 {"format", reference->format},
                                                 {"points", reference->points}}
                                : nlohmann::json(nullptr);
  return json;
}

absl::StatusOr<ReferenceSummary> ReadPlyHeader(const fs::path& path,
                                               const std::string& display_name) {
  auto bad = [&](std::string_view why) {
    return absl::InvalidArgumentError(absl::StrCat(display_name, ": ", AbslView(why)));
  };
  std::ifstream in(path, std::ios::binary);
  if (!in) return bad("cannot open");
  std::string line;
  if (!std::getline(in, line) || absl::StripTrailingAsciiWhitespace(line) != "ply") {
    return bad("not a PLY file (first line is not \"ply\")");
  }
  ReferenceSummary summary;
  summary.file = display_name;
  std::string format;
  bool in_vertex = false, saw_vertex = false, ended = false;
  int64_t vertex_bytes = 0;  // bytes of one vertex in a binary file; -1 when not computable
  int64_t other_element_bytes = 0;
  static const std::map<std::string, int, std::less<>> kTypeBytes = {
      {"char", 1},  {"uchar", 1},   {"int8", 1},   {"uint8", 1},  {"short", 2}, {"ushort", 2},
      {"int16", 2}, {"uint16", 2},  {"int", 4},    {"uint", 4},   {"int32", 4}, {"uint32", 4},
      {"float", 4}, {"float32", 4}, {"double", 8}, {"float64", 8}};
  int64_t current_count = 0;
  int64_t* current_bytes = nullptr;
  for (int lines = 0; lines < 10000 && std::getline(in, line); ++lines) {
    std::vector<std::string> words =
        absl::StrSplit(absl::StripAsciiWhitespace(line), ' ', absl::SkipEmpty());
    if (words.empty()) continue;
    if (words[0] == "format") {
      if (words.size() < 3 || (words[1] != "ascii" && words[1] != "binary_little_endian" &&
                               words[1] != "binary_big_endian")) {
        return bad(absl::StrCat("unknown PLY format line \"", line, "\""));
      }
      format = words[1];
    } else if (words[0] == "element") {
      int64_t count = 0;
      if (words.size() < 3 || !absl::SimpleAtoi(words[2], &count) || count < 0) {
        return bad(absl::StrCat("bad element line \"", line, "\""));
      }
      in_vertex = words[1] == "vertex";
      if (in_vertex) {
        saw_vertex = true;
        summary.points = count;
        current_bytes = &vertex_bytes;
      } else {
        current_bytes = nullptr;  // other elements: their size is only counted when fixed
      }
      current_count = count;
    } else if (words[0] == "property") {
      if (words.size() >= 2 && words[1] == "list") {
        if (in_vertex)
          vertex_bytes = -1;
        else if (current_count > 0)
          other_element_bytes = -1;
        continue;
      }
      auto type = words.size() >= 3 ? kTypeBytes.find(words[1]) : kTypeBytes.end();
      if (type == kTypeBytes.end()) return bad(absl::StrCat("bad property line \"", line, "\""));
      if (current_bytes != nullptr && *current_bytes >= 0) *current_bytes += type->second;
      if (!in_vertex && other_element_bytes >= 0)
        other_element_bytes += type->second * current_count;
    } else if (words[0] == "end_header") {
      ended = true;
      break;
    } else if (words[0] != "comment" && words[0] != "obj_info") {
      return bad(absl::StrCat("unexpected PLY header line \"", line, "\""));
    }
  }
  if (!ended) return bad("PLY header has no end_header line");
  if (format.empty()) return bad("PLY header has no format line");
  if (!saw_vertex) return bad("PLY file has no vertex element");
  if (summary.points == 0) return bad("PLY file has no points");
  summary.format = absl::StrCat("ply ", format);
  if (format != "ascii" && vertex_bytes > 0) {
    std::error_code error;
    const int64_t body = static_cast<int64_t>(fs::file_size(path, error)) - in.tellg();
    if (!error && body < vertex_bytes * summary.points) {
      return bad(absl::StrCat("PLY body is truncated: ", body, " bytes for ", summary.points,
                              " vertices of ", vertex_bytes, " bytes"));
    }
  }
  return summary;
}

absl::StatusOr<ReferenceSummary> ReadLasHeader(const fs::path& path,
                                               const std::string& display_name) {
  auto bad = [&](std::string_view why) {
    return absl::InvalidArgumentError(absl::StrCat(display_name, ": ", AbslView(why)));
  };
  std::ifstream in(path, std::ios::binary);
  unsigned char header[375] = {};
  in.read(reinterpret_cast<char*>(header), sizeof(header));
  const std::streamsize got = in.gcount();
  if (got < 227 || std::string_view(reinterpret_cast<char*>(header), 4) != "LASF") {
    return bad("not a LAS file (no LASF signature in a 227-byte header)");
  }
  auto u32 = [&](size_t offset) {
    return static_cast<uint32_t>(header[offset]) | static_cast<uint32_t>(header[offset + 1]) << 8 |
           static_cast<uint32_t>(header[offset + 2]) << 16 |
           static_cast<uint32_t>(header[offset + 3]) << 24;
  };
  const int major = header[24], minor = header[25];
  ReferenceSummary summary;
  summary.file = display_name;
  summary.format = absl::StrCat("las ", major, ".", minor);
  summary.points = u32(107);  // legacy point count (LAS 1.0-1.4)
  if (summary.points == 0 && minor >= 4 && got >= 255) {
    summary.points = static_cast<int64_t>(u32(247)) | static_cast<int64_t>(u32(251)) << 32;
  }
  if (summary.points == 0) return bad("LAS file has no points");
  return summary;
}

ValidateSummary InspectBlock(const ValidateOptions& options, const ValidateInputs& inputs,
                             Progress& progress) {
  const auto started = std::chrono::steady_clock::now();
  ValidateSummary summary;
  IssueList issues(summary, std::max(1, options.max_listed_issues));
  auto finish = [&]() -> ValidateSummary {
    summary.seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    return summary;
  };
  if (absl::Status s = options.Check(); !s.ok()) {
    issues.Error("options", std::string(s.message()));
    return finish();
  }

  // 1. The manifest: schema and cross-field checks of api::ParseBlock.
  progress.Report(0, "reading block.json");
  const fs::path manifest_path = inputs.dataset_dir / "block.json";
  std::optional<std::string> manifest_text = ReadWholeFile(manifest_path);
  if (!manifest_text) {
    issues.Error("block.json", "block.json: missing from the dataset");
    return finish();
  }
  summary.bytes_read += static_cast<int64_t>(manifest_text->size());
  absl::StatusOr<api::Block> parsed = api::ParseBlockText(*manifest_text);
  if (!parsed.ok()) {
    std::string field = api::FieldOf(parsed.status());
    std::string message(parsed.status().message());
    issues.Error(field.empty() ? "block.json" : field,
                 field.empty() ? absl::StrCat("block.json: ", message) : message);
    return finish();
  }
  const api::Block& block = *parsed;
  summary.block_name = block.name;
  summary.crs = block.crs;
  summary.sensors = static_cast<int>(block.sensors.size());
  summary.images = static_cast<int>(block.images.size());
  summary.gcps = static_cast<int>(block.gcps.size());

  // 2. Every referenced file present. Later checks skip what is missing.
  std::set<std::string> present;
  for (const std::string& file : api::BlockFiles(block)) {
    std::error_code error;
    fs::path path = inputs.dataset_dir / file;
    if (fs::is_regular_file(path, error)) {
      present.insert(file);
    } else {
      issues.Error(file, absl::StrCat(file, ": missing from the dataset"));
    }
  }

  // 3. Images: decodable, sensor's size, sha256. Masks: single channel, sensor's size.
  std::map<std::string, const api::Sensor*> sensor_by_id;
  for (const api::Sensor& sensor : block.sensors) {
    sensor_by_id[sensor.id] = &sensor;
    summary.images_per_sensor[sensor.id] = 0;
  }
  // Each mask file is decoded once, then compared with every sensor size that uses it.
  std::map<std::string, std::set<const api::Sensor*>> mask_users;
  for (const api::Sensor& sensor : block.sensors) {
    if (sensor.mask) mask_users[*sensor.mask].insert(&sensor);
  }
  // Counts and mask users first (cheap, in order), then the files in parallel: decoding
  // dominates and every image is independent.
  std::vector<const api::Sensor*> image_sensor(block.images.size(), nullptr);
  for (size_t i = 0; i < block.images.size(); ++i) {
    const api::Image& image = block.images[i];
    auto it = sensor_by_id.find(image.sensor);
    if (it ==
        sensor_by_id.end()) {  // ParseBlock rejects this; kept so a change there cannot crash us
      issues.Error(absl::StrCat("/images/", i, "/sensor"),
                   absl::StrCat("/images/", i, "/sensor: unknown sensor '", image.sensor, "'"));
      continue;
    }
    image_sensor[i] = it->second;
    ++summary.images_per_sensor[it->second->id];
    ++summary.images_per_platform[std::string(api::PlatformName(it->second->platform))];
    if (image.mask) mask_users[*image.mask].insert(it->second);
  }
  struct ImageResult {
    std::vector<ValidateIssue> errors;
    int64_t bytes = 0;
  };
  std::vector<ImageResult> results(block.images.size());
  std::mutex progress_mutex;
  size_t images_done = 0;
  const double total_steps = static_cast<double>(block.images.size() + 1);
  auto check_image = [&](size_t i) {
    const api::Image& image = block.images[i];
    const api::Sensor* sensor = image_sensor[i];
    ImageResult& result = results[i];
    auto error = [&](std::string message) {
      result.errors.push_back({image.file, absl::StrCat(image.file, ": ", message)});
    };
    if (sensor == nullptr || !present.count(image.file)) return;
    std::optional<std::string> data = ReadWholeFile(inputs.dataset_dir / image.file);
    if (!data) return error("cannot be read");
    result.bytes = static_cast<int64_t>(data->size());
    if (options.verify_sha256 && image.sha256) {
      std::string actual = api::Sha256Hex(*data);
      if (actual != absl::AsciiStrToLower(*image.sha256)) {
        error(absl::StrCat("sha256 ", actual, " differs from the manifest's ", *image.sha256));
      }
    }
    cv::Mat decoded;
    try {
      decoded = Decode(*data);
    } catch (const cv::Exception& e) {
      if (e.code == cv::Error::StsNoMem) throw std::bad_alloc();
      decoded.release();
    }
    if (decoded.empty()) return error("not a decodable image");
    if (IsJpeg(*data) && !JpegHasEndMarker(*data)) {
      return error("truncated JPEG (no end-of-image marker)");
    }
    if (decoded.cols != sensor->width || decoded.rows != sensor->height) {
      error(absl::StrCat("image is ", SizeText(decoded.cols, decoded.rows), " pixels but sensor '",
                         sensor->id, "' is ", SizeText(sensor->width, sensor->height)));
    }
  };
  tbb::parallel_for(tbb::blocked_range<size_t>(0, block.images.size(), 1),
                    [&](const tbb::blocked_range<size_t>& range) {
                      for (size_t i = range.begin(); i != range.end(); ++i) {
                        check_image(i);
                        // Under the lock, so the reported fractions only grow.
                        std::lock_guard lock(progress_mutex);
                        ++images_done;
                        progress.Report(images_done / total_steps,
                                        absl::StrCat("image ", i + 1, "/", block.images.size(),
                                                     ": ", block.images[i].file));
                      }
                    });
  for (ImageResult& result : results) {  // manifest order, whatever order the threads ran in
    summary.bytes_read += result.bytes;
    for (ValidateIssue& issue : result.errors) {
      issues.Error(std::move(issue.field), std::move(issue.message));
    }
  }
  for (const auto& [mask, users] : mask_users) {
    ++summary.masks;
    if (!present.count(mask)) continue;
    std::optional<std::string> data = ReadWholeFile(inputs.dataset_dir / mask);
    if (!data) {
      issues.Error(mask, absl::StrCat(mask, ": cannot be read"));
      continue;
    }
    summary.bytes_read += static_cast<int64_t>(data->size());
    cv::Mat decoded;
    try {
      decoded = Decode(*data);
    } catch (const cv::Exception& e) {
      if (e.code == cv::Error::StsNoMem) throw std::bad_alloc();
    }
    if (decoded.empty()) {
      issues.Error(mask, absl::StrCat(mask, ": mask is not a decodable image"));
      continue;
    }
    if (decoded.channels() != 1) {
      issues.Error(mask, absl::StrCat(mask, ": mask has ", decoded.channels(),
                                      " channels; a mask must be single-channel (white = usable)"));
    }
    for (const api::Sensor* sensor : users) {
      if (decoded.cols != sensor->width || decoded.rows != sensor->height) {
        issues.Error(mask, absl::StrCat(mask, ": mask is ", SizeText(decoded.cols, decoded.rows),
                                        " pixels but sensor '", sensor->id, "' is ",
                                        SizeText(sensor->width, sensor->height)));
      }
    }
  }
  for (const api::Sensor& sensor : block.sensors) {
    if (summary.images_per_sensor[sensor.id] == 0) {
      issues.Warning(absl::StrCat("/sensors/", &sensor - block.sensors.data()),
                     absl::StrCat("sensor '", sensor.id, "' has no images"));
    }
  }

  // 4. Ground control: observations inside their image; unobserved or weak GCPs are warned about.
  for (size_t g = 0; g < block.gcps.size(); ++g) {
    const api::Gcp& gcp = block.gcps[g];
    const std::string pointer = absl::StrCat("/gcps/", g);
    (gcp.role == api::GcpRole::kControl ? summary.control_gcps : summary.check_gcps)++;
    int valid_observations = 0;
    for (size_t o = 0; o < gcp.observations.size(); ++o) {
      const api::GcpObservation& observation = gcp.observations[o];
      const std::string where = absl::StrCat(pointer, "/observations/", o);
      ++summary.gcp_observations;
      const api::Image* image = api::FindImage(block, observation.image);
      const api::Sensor* sensor =
          image && sensor_by_id.count(image->sensor) ? sensor_by_id[image->sensor] : nullptr;
      if (sensor == nullptr) {
        issues.Error(where, absl::StrCat(where, ": GCP '", gcp.id, "' observed in unknown image '",
                                         observation.image, "'"));
        continue;
      }
      if (!(observation.u >= 0 && observation.u <= sensor->width && observation.v >= 0 &&
            observation.v <= sensor->height)) {
        issues.Error(where, absl::StrCat(where, ": GCP '", gcp.id, "' observation (", observation.u,
                                         ", ", observation.v, ") lies outside ", observation.image,
                                         " (", SizeText(sensor->width, sensor->height), ")"));
        continue;
      }
      ++valid_observations;
    }
    // A GCP nobody sees is not wrong data (a survey often measures more points than the images
    // cover, and simulated blocks do the same); it is only of no use, so it is a warning, as is a
    // control GCP with fewer observations than bundle adjustment needs (SfM makes that an error
    // when too few usable control points remain).
    if (gcp.observations.empty()) {
      issues.Warning(pointer, absl::StrCat(pointer, ": ", GcpRoleText(gcp.role), " GCP '", gcp.id,
                                           "' is not observed in any image; it is not used"));
    } else if (gcp.role == api::GcpRole::kControl &&
               valid_observations < options.min_control_observations) {
      issues.Warning(pointer,
                     absl::StrCat(pointer, ": control GCP '", gcp.id, "' has ", valid_observations,
                                  " observation(s); bundle adjustment needs at least ",
                                  options.min_control_observations));
    }
  }

  // 5. The reference cloud.
  if (block.reference && present.count(block.reference->file)) {
    const std::string& file = block.reference->file;
    const fs::path path = inputs.dataset_dir / file;
    std::string lower = absl::AsciiStrToLower(file);
    absl::StatusOr<ReferenceSummary> reference =
        absl::EndsWith(lower, ".las") ? ReadLasHeader(path, file) : ReadPlyHeader(path, file);
    if (reference.ok()) {
      summary.reference = *reference;
    } else {
      issues.Error(file, std::string(reference.status().message()));
    }
  }
  progress.Report(1,
                  absl::StrCat("validated ", block.images.size(), " images: ", summary.error_count,
                               " errors, ", summary.warning_count, " warnings"));
  return finish();
}

absl::Status StatusOfSummary(const ValidateSummary& summary) {
  if (summary.ok()) return absl::OkStatus();
  const ValidateIssue& first = summary.errors.front();
  std::string message = first.message;
  if (summary.error_count > 1) {
    absl::StrAppend(&message, " (and ", summary.error_count - 1, " more error",
                    summary.error_count > 2 ? "s" : "", ", listed in the stage log)");
  }
  return api::WithField(absl::InvalidArgumentError(message), first.field);
}

absl::StatusOr<ValidateSummary> RunValidate(const ValidateOptions& options,
                                            const ValidateInputs& inputs, Progress& progress) {
  ValidateSummary summary = InspectBlock(options, inputs, progress);
  if (absl::Status s = StatusOfSummary(summary); !s.ok()) return s;
  return summary;
}

}  // namespace citymesh::validate
