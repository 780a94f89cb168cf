#include "replay/line_reader.h"

#include <filesystem>
#include <utility>

namespace bandit::replay::internal {

LineLogReader::LineLogReader(std::string path, std::unique_ptr<LineReader> lines,
                             ReadOptions read)
    : path_(std::move(path)),
      file_name_(std::filesystem::path(path_).filename().string()),
      lines_(std::move(lines)),
      read_(read) {}

absl::StatusOr<bool> LineLogReader::Next(LoggedEvent* event) {
  while (auto text = lines_->Next()) {
    if (text->find_first_not_of(" \t") == std::string_view::npos) continue;
    absl::StatusOr<Row> row = ParseLine(*text, event);
    if (!row.ok()) {
      if (!read_.skip_bad) return row.status();
      ++stats_.skipped;
      if (static_cast<int>(stats_.messages.size()) < read_.max_messages) {
        stats_.messages.emplace_back(row.status().message());
      }
      continue;
    }
    if (*row == Row::kFiltered) {
      ++stats_.filtered;
      continue;
    }
    ++stats_.rows;
    return true;
  }
  if (lines_->read_error()) return absl::InternalError(absl::StrCat(path_, ": read error"));
  return false;
}

absl::Status LineLogReader::Rewind() {
  if (absl::Status s = lines_->Rewind(); !s.ok()) return s;
  stats_ = ReadStats();
  for (int i = header_lines(); i > 0; --i) lines_->Next();
  return absl::OkStatus();
}

}  // namespace bandit::replay::internal
