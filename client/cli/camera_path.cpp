#include "client/cli/camera_path.h"

#include <fmt/format.h>

#include <cmath>
#include <fstream>
#include <glm/trigonometric.hpp>
#include <nlohmann/json.hpp>
#include <sstream>

#include "absl/strings/str_split.h"
#include "absl/strings/numbers.h"
#include "absl/strings/ascii.h"

namespace shardcast::client {
namespace {

constexpr const char* kCsvHeader =
    "eye_x,eye_y,eye_z,target_x,target_y,target_z,up_x,up_y,up_z,fov_y_deg,width,height";

absl::StatusOr<glm::dvec3> vec3(const nlohmann::json& value, const char* name) {
  if (!value.is_array() || value.size() != 3 || !value[0].is_number() || !value[1].is_number() ||
      !value[2].is_number()) {
    return absl::InvalidArgumentError(fmt::format("\"{}\" is not an array of 3 numbers", name));
  }
  return glm::dvec3(value[0].get<double>(), value[1].get<double>(), value[2].get<double>());
}

absl::StatusOr<scene::Camera> json_camera(const nlohmann::json& entry) {
  if (!entry.is_object()) return absl::InvalidArgumentError("not an object");
  scene::Camera camera;
  for (auto [name, field] : {std::pair{"eye", &camera.eye}, std::pair{"target", &camera.target},
                             std::pair{"up", &camera.up}}) {
    if (!entry.contains(name)) {
      if (field == &camera.up) continue;
      return absl::InvalidArgumentError(fmt::format("no \"{}\"", name));
    }
    absl::StatusOr<glm::dvec3> v = vec3(entry[name], name);
    if (!v.ok()) return v.status();
    *field = *v;
  }
  if (entry.contains("fov_y_deg")) {
    if (!entry["fov_y_deg"].is_number()) return absl::InvalidArgumentError("fov_y_deg: not a number");
    camera.fov_y_deg = entry["fov_y_deg"].get<double>();
  }
  for (auto [name, field] :
       {std::pair{"width", &camera.width}, std::pair{"height", &camera.height}}) {
    if (!entry.contains(name) || !entry[name].is_number_unsigned()) {
      return absl::InvalidArgumentError(fmt::format("\"{}\" is not a positive integer", name));
    }
    *field = entry[name].get<std::uint32_t>();
  }
  return camera;
}

absl::StatusOr<std::vector<scene::Camera>> read_json(const std::filesystem::path& path,
                                                     std::istream& in) {
  nlohmann::json document = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
  if (document.is_discarded()) {
    return absl::InvalidArgumentError(fmt::format("{}: not JSON", path.string()));
  }
  const nlohmann::json& list =
      document.is_object() && document.contains("cameras") ? document["cameras"] : document;
  if (!list.is_array()) {
    return absl::InvalidArgumentError(
        fmt::format("{}: neither an array of cameras nor {{\"cameras\": [...]}}", path.string()));
  }
  std::vector<scene::Camera> cameras;
  for (std::size_t i = 0; i < list.size(); ++i) {
    absl::StatusOr<scene::Camera> camera = json_camera(list[i]);
    if (!camera.ok()) {
      return absl::InvalidArgumentError(fmt::format("{}: camera {}: {}", path.string(), i,
                                                    std::string(camera.status().message())));
    }
    cameras.push_back(*camera);
  }
  return cameras;
}

absl::StatusOr<std::vector<scene::Camera>> read_csv(const std::filesystem::path& path,
                                                    std::istream& in) {
  std::string line;
  if (!std::getline(in, line) || absl::StripAsciiWhitespace(line) != kCsvHeader) {
    return absl::InvalidArgumentError(
        fmt::format("{}: the first line must be the header {}", path.string(), kCsvHeader));
  }
  std::vector<scene::Camera> cameras;
  for (int number = 2; std::getline(in, line); ++number) {
    if (absl::StripAsciiWhitespace(line).empty()) continue;
    const std::vector<std::string> fields =
        absl::StrSplit(absl::StripAsciiWhitespace(line), ',');
    std::vector<double> values;
    for (const std::string& field : fields) {
      double v = 0.0;
      if (!absl::SimpleAtod(field, &v)) {
        return absl::InvalidArgumentError(
            fmt::format("{}:{}: \"{}\" is not a number", path.string(), number, field));
      }
      values.push_back(v);
    }
    if (values.size() != 12 || values[10] < 1.0 || values[11] < 1.0 ||
        values[10] != static_cast<std::uint32_t>(values[10]) ||
        values[11] != static_cast<std::uint32_t>(values[11])) {
      return absl::InvalidArgumentError(fmt::format(
          "{}:{}: want 12 values (width and height positive integers)", path.string(), number));
    }
    scene::Camera camera;
    camera.eye = {values[0], values[1], values[2]};
    camera.target = {values[3], values[4], values[5]};
    camera.up = {values[6], values[7], values[8]};
    camera.fov_y_deg = values[9];
    camera.width = static_cast<std::uint32_t>(values[10]);
    camera.height = static_cast<std::uint32_t>(values[11]);
    cameras.push_back(camera);
  }
  return cameras;
}

}  // namespace

absl::StatusOr<std::vector<scene::Camera>> read_camera_path(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(fmt::format("{}: cannot open", path.string()));
  absl::StatusOr<std::vector<scene::Camera>> cameras =
      path.extension() == ".csv" ? read_csv(path, in) : read_json(path, in);
  if (!cameras.ok()) return cameras;
  if (cameras->empty()) {
    return absl::InvalidArgumentError(fmt::format("{}: no cameras", path.string()));
  }
  for (std::size_t i = 0; i < cameras->size(); ++i) {
    if (absl::Status valid = scene::validate((*cameras)[i]); !valid.ok()) {
      return absl::InvalidArgumentError(fmt::format("{}: camera {}: {}", path.string(), i,
                                                    std::string(valid.message())));
    }
  }
  return cameras;
}

scene::Camera turned_camera(const scene::Bounds3d& box, double degrees, std::uint32_t width,
                            std::uint32_t height) {
  scene::Camera c = scene::orbit_camera(box, 0, width, height);
  const glm::dvec3 centre = 0.5 * (box.lo + box.hi);
  const double a = glm::radians(degrees);
  const glm::dvec3 d = c.eye - centre;
  c.eye = centre + glm::dvec3(d.x * std::cos(a) + d.z * std::sin(a), d.y,
                              -d.x * std::sin(a) + d.z * std::cos(a));
  return c;
}

}  // namespace shardcast::client
