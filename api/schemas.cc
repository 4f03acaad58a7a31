#include "api/schemas.h"

#include <algorithm>
#include <map>
#include <memory>
#include <string>
#include <valijson/adapters/nlohmann_json_adapter.hpp>
#include <valijson/schema.hpp>
#include <valijson/schema_parser.hpp>
#include <valijson/validation_results.hpp>
#include <valijson/validator.hpp>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "api/absl_compat.h"
#include "api/embedded_schemas.h"
#include "api/problem.h"

namespace citymesh::api {
namespace {

constexpr std::string_view kSuffix = ".schema.json";

struct LoadedSchema {
  std::string_view text;
  std::unique_ptr<valijson::Schema> schema;
  std::string load_error;  // non-empty when the embedded file is broken (a build defect)
};

// valijson (Debian 1.0) checks a "format" by calling asString() on the value whatever its type,
// and that aborts the process for an array or a boolean: {"time": [1]} in a manifest would kill
// the server (found by tests/fuzz block). Every "format" keyword is therefore moved under
// {"if": {"type": "string"}, "then": {"format": ...}}, which applies it to strings only; the
// "type" beside it still refuses everything else. A "format" whose value is not a string is a
// property name (block.schema.json has a property called "format") and is left alone.
void GuardFormats(nlohmann::json& schema) {
  if (schema.is_array()) {
    for (auto& item : schema) GuardFormats(item);
    return;
  }
  if (!schema.is_object()) return;
  for (auto& [key, value] : schema.items()) GuardFormats(value);
  auto format = schema.find("format");
  if (format == schema.end() || !format->is_string()) return;
  nlohmann::json guarded = {{"if", {{"type", "string"}}}, {"then", {{"format", *format}}}};
  schema.erase(format);
  if (schema.contains("if") || schema.contains("then")) {
    // Keep an existing condition: the guarded format joins it through allOf.
    schema["allOf"].push_back(std::move(guarded));
  } else {
    schema.update(guarded);
  }
}

// Parsed once, on first use, and read-only afterwards, so concurrent validations share it.
const std::map<std::string, LoadedSchema, std::less<>>& Schemas() {
  static const auto* schemas = [] {
    auto* out = new std::map<std::string, LoadedSchema, std::less<>>();
    for (const auto& [file, text] : internal::EmbeddedSchemaFiles()) {
      if (!absl::EndsWith(ToAbsl(file), ToAbsl(kSuffix))) continue;
      std::string name(file.substr(0, file.size() - kSuffix.size()));
      LoadedSchema& loaded = (*out)[name];
      loaded.text = text;
      try {
        nlohmann::json doc = nlohmann::json::parse(text);
        GuardFormats(doc);
        loaded.schema = std::make_unique<valijson::Schema>();
        valijson::SchemaParser parser(valijson::SchemaParser::kDraft7);
        valijson::adapters::NlohmannJsonAdapter adapter(doc);
        parser.populateSchema(adapter, *loaded.schema);
      } catch (const std::exception& e) {
        loaded.schema.reset();
        loaded.load_error = absl::StrCat("schema ", name, " does not load: ", e.what());
      }
    }
    return out;
  }();
  return *schemas;
}

std::string EscapePointerToken(std::string_view token) {
  return absl::StrReplaceAll(ToAbsl(token), {{"~", "~0"}, {"/", "~1"}});
}

// valijson's context is {"<root>", "[images]", "[3]", ...}; RFC 6901 pointer "/images/3".
std::string PointerOf(const std::vector<std::string>& context) {
  std::string pointer;
  for (std::size_t i = 1; i < context.size(); ++i) {
    std::string_view token = context[i];
    if (token.size() >= 2 && token.front() == '[' && token.back() == ']') {
      token = token.substr(1, token.size() - 2);
    }
    absl::StrAppend(&pointer, "/", EscapePointerToken(token));
  }
  return pointer;
}

// Returns the quoted name in "... 'NAME'." descriptions.
std::optional<std::string> QuotedName(std::string_view description) {
  std::size_t end = description.rfind('\'');
  if (end == std::string_view::npos || end == 0) return std::nullopt;
  std::size_t begin = description.rfind('\'', end - 1);
  if (begin == std::string_view::npos) return std::nullopt;
  return std::string(description.substr(begin + 1, end - begin - 1));
}

// Rewrites valijson's property-level errors so the pointer names the property itself.
bool Refine(std::string& pointer, std::string& description) {
  if (absl::StartsWith(description, "Missing required property")) {
    if (auto name = QuotedName(description)) {
      absl::StrAppend(&pointer, "/", EscapePointerToken(*name));
      description = "required property is missing";
      return true;
    }
  } else if (absl::StrContains(description, "could not be validated using 'properties'")) {
    if (auto name = QuotedName(description)) {
      absl::StrAppend(&pointer, "/", EscapePointerToken(*name));
      description = "unknown property (not in the schema; a typo?)";
      return true;
    }
  }
  return false;
}

}  // namespace

std::vector<std::string_view> SchemaNames() {
  std::vector<std::string_view> names;
  for (const auto& [name, loaded] : Schemas()) names.push_back(name);
  return names;
}

std::string_view SchemaText(std::string_view schema) {
  auto it = Schemas().find(schema);
  return it == Schemas().end() ? std::string_view() : it->second.text;
}

absl::Status ValidateAgainstSchema(std::string_view schema, const nlohmann::json& json) {
  auto it = Schemas().find(schema);
  if (it == Schemas().end())
    return absl::NotFoundError(absl::StrCat("no schema '", ToAbsl(schema), "'"));
  if (!it->second.schema) return absl::InternalError(it->second.load_error);

  valijson::Validator validator(valijson::Validator::kStrongTypes);
  valijson::ValidationResults results;
  valijson::adapters::NlohmannJsonAdapter adapter(json);
  if (validator.validate(*it->second.schema, adapter, &results)) return absl::OkStatus();

  // Errors of a nested value come before the summaries of its parents ("Failed to validate
  // item #3..."), so the first error that is not such a summary is the most specific one.
  std::vector<valijson::ValidationResults::Error> errors;
  valijson::ValidationResults::Error error;
  while (results.popError(error)) errors.push_back(error);
  const valijson::ValidationResults::Error* chosen = errors.empty() ? nullptr : &errors.front();
  for (const auto& e : errors) {
    if (!absl::StartsWith(e.description, "Failed to validate")) {
      chosen = &e;
      break;
    }
  }
  std::string pointer = chosen ? PointerOf(chosen->context) : "";
  std::string description = chosen ? chosen->description : "does not match the schema";
  bool refined = Refine(pointer, description);
  if (!refined) {
    // Show the offending value: "type" and "pattern" errors do not say what was found.
    try {
      std::string shown = json.at(nlohmann::json::json_pointer(pointer)).dump();
      if (shown.size() > 80) shown = shown.substr(0, 77) + "...";
      absl::StrAppend(&description, " (got ", shown, ")");
    } catch (const nlohmann::json::exception&) {
    }
  }
  std::string message = absl::StrCat(pointer.empty() ? "(document)" : pointer, ": ", description);
  return WithField(absl::InvalidArgumentError(message), pointer);
}

namespace {
// The deepest nesting of arrays and objects in JSON text, strings skipped. A scan before parsing
// (rather than a parser callback) bounds the depth whatever the parser does with callbacks.
int MaxNestingDepth(std::string_view text) {
  int depth = 0, deepest = 0;
  bool in_string = false, escaped = false;
  for (char c : text) {
    if (in_string) {
      if (escaped) escaped = false;
      else if (c == '\\') escaped = true;
      else if (c == '"') in_string = false;
      continue;
    }
    if (c == '"') in_string = true;
    else if (c == '[' || c == '{') deepest = std::max(deepest, ++depth);
    else if (c == ']' || c == '}') --depth;
  }
  return deepest;
}
}  // namespace

absl::StatusOr<nlohmann::json> ParseJsonText(std::string_view text) {
  // nlohmann parses any depth, but recursive consumers (dump, validators, checks) would overflow
  // the stack on "[[[[..." bodies; no citymesh document nests anywhere near this deep.
  constexpr int kMaxDepth = 64;
  if (MaxNestingDepth(text) > kMaxDepth) {
    return WithField(absl::InvalidArgumentError(
                         absl::StrCat("malformed JSON: nested deeper than ", kMaxDepth, " levels")),
                     "");
  }
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    // nlohmann's what() reads "[json.exception.parse_error.101] parse error at line 1, ...".
    std::string what = e.what();
    std::size_t bracket = what.find("] ");
    if (bracket != std::string::npos) what = what.substr(bracket + 2);
    return WithField(absl::InvalidArgumentError(absl::StrCat("malformed JSON: ", what)), "");
  }
}

}  // namespace citymesh::api
