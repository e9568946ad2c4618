#pragma once
// A small text file read whole (TLS certificates, keys, tokens): NOT_FOUND naming the file and
// what it was for when it cannot be opened.

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <string_view>

#include <fmt/format.h>

#include "absl/status/statusor.h"

namespace shardcast {

inline absl::StatusOr<std::string> read_text_file(const std::filesystem::path& path,
                                                  std::string_view what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(fmt::format("{} {}: cannot open", what, path.string()));
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

}  // namespace shardcast
