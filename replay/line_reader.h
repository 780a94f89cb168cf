// Internal to the log readers: a buffered line reader over a file, the LogReader base every
// line-per-event format shares (LineLogReader), and small parsing helpers. Lines are returned as
// string_views into an internal buffer (valid until the next call), so reading does not allocate
// once the buffer has grown to the longest line.
//
// Threading: one thread at a time.
#ifndef REPLAY_LINE_READER_H_
#define REPLAY_LINE_READER_H_

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "replay/logged_event.h"

namespace bandit::replay::internal {

class LineReader {
 public:
  static absl::StatusOr<std::unique_ptr<LineReader>> Open(const std::string& path) {
    std::FILE* f = std::fopen(path.c_str(), "rb");
    if (f == nullptr) return absl::NotFoundError(absl::StrCat("cannot open ", path));
    std::fseek(f, 0, SEEK_END);
    const long size = std::ftell(f);
    std::fseek(f, 0, SEEK_SET);
    return std::unique_ptr<LineReader>(new LineReader(f, size < 0 ? 0 : size));
  }
  ~LineReader() { std::fclose(file_); }
  LineReader(const LineReader&) = delete;
  LineReader& operator=(const LineReader&) = delete;

  // The next line without its "\n" (and "\r"), or nullopt at the end of the file.
  std::optional<std::string_view> Next() {
    for (;;) {
      const char* begin = buf_.data() + pos_;
      const char* end = buf_.data() + len_;
      const void* nl = pos_ < len_ ? std::memchr(begin, '\n', end - begin) : nullptr;
      if (nl != nullptr) {
        const char* e = static_cast<const char*>(nl);
        pos_ = e - buf_.data() + 1;
        consumed_ += e - begin + 1;
        ++line_;
        if (e > begin && e[-1] == '\r') --e;
        return std::string_view(begin, e - begin);
      }
      if (eof_) {
        if (pos_ >= len_) return std::nullopt;
        // Last line without a newline.
        std::string_view rest(begin, end - begin);
        consumed_ += rest.size();
        pos_ = len_;
        ++line_;
        if (!rest.empty() && rest.back() == '\r') rest.remove_suffix(1);
        return rest;
      }
      Fill();
    }
  }

  absl::Status Rewind() {
    if (std::fseek(file_, 0, SEEK_SET) != 0) return absl::InternalError("seek failed");
    pos_ = len_ = 0;
    eof_ = false;
    line_ = 0;
    consumed_ = 0;
    return absl::OkStatus();
  }

  int64_t line() const { return line_; }  // 1-based number of the line last returned
  double progress() const {
    return size_ > 0 ? static_cast<double>(consumed_) / static_cast<double>(size_) : 1.0;
  }
  bool read_error() const { return std::ferror(file_) != 0; }

 private:
  static constexpr size_t kChunk = 1 << 20;

  // A file smaller than a chunk gets a buffer of about its size (Fill still grows it for long
  // lines), so opening many small files does not zero-fill 1 MiB each.
  LineReader(std::FILE* f, int64_t size) : file_(f), size_(size) {
    buf_.resize(std::clamp<size_t>(static_cast<size_t>(size) + 1, 4096, kChunk));
  }

  void Fill() {
    // Keep the unread tail, then read more after it (growing for very long lines).
    const size_t tail = len_ - pos_;
    if (pos_ > 0) {
      std::memmove(buf_.data(), buf_.data() + pos_, tail);
      pos_ = 0;
      len_ = tail;
    }
    if (buf_.size() - len_ < kChunk / 2) buf_.resize(buf_.size() * 2);
    const size_t got = std::fread(buf_.data() + len_, 1, buf_.size() - len_, file_);
    len_ += got;
    if (got == 0) eof_ = true;
  }

  std::FILE* file_;
  int64_t size_;
  std::vector<char> buf_;
  size_t pos_ = 0;
  size_t len_ = 0;
  bool eof_ = false;
  int64_t line_ = 0;
  int64_t consumed_ = 0;
};

// A LogReader over a file with one event per line (OBD CSV, DSJSON, the decision log): Next()
// skips blank lines, turns each other line into an event with ParseLine, and handles what every
// format shares: a malformed line ends reading with its "file:line: what" error, or with
// ReadOptions::skip_bad is counted and skipped (its message kept); a well-formed line a filter
// leaves out is counted as filtered; a read error is Internal.
class LineLogReader : public LogReader {
 public:
  absl::StatusOr<bool> Next(LoggedEvent* event) final;
  // Back to the first event after the header_lines(); stats are reset.
  absl::Status Rewind() final;
  double progress() const final { return lines_->progress(); }
  const ReadStats& stats() const final { return stats_; }

 protected:
  // What ParseLine made of a well-formed line.
  enum class Row { kEvent, kFiltered };

  LineLogReader(std::string path, std::unique_ptr<LineReader> lines, ReadOptions read);

  // Parses one non-blank line (number line()) into *event. An error means the line is
  // malformed: InvalidArgument "file:line: what" (RowError).
  virtual absl::StatusOr<Row> ParseLine(std::string_view line, LoggedEvent* event) = 0;
  // Lines before the first event that Rewind skips (a CSV header). Default 0.
  virtual int header_lines() const { return 0; }

  LineReader& lines() { return *lines_; }
  int64_t line() const { return lines_->line(); }
  const std::string& path() const { return path_; }
  const std::string& file_name() const { return file_name_; }  // for messages

 private:
  std::string path_;
  std::string file_name_;
  std::unique_ptr<LineReader> lines_;
  ReadOptions read_;
  ReadStats stats_;
};

// Splits `line` at `sep` into *fields (cleared first; keeps its capacity).
inline void SplitFields(std::string_view line, char sep, std::vector<std::string_view>* fields) {
  fields->clear();
  size_t start = 0;
  for (;;) {
    const size_t p = line.find(sep, start);
    if (p == std::string_view::npos) {
      fields->push_back(line.substr(start));
      return;
    }
    fields->push_back(line.substr(start, p - start));
    start = p + 1;
  }
}

// Whole-field number parsing: the entire field must be consumed and the value finite.
inline bool ParseDouble(std::string_view s, double* out) {
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), *out);
  return r.ec == std::errc() && r.ptr == s.data() + s.size() && std::isfinite(*out);
}

inline bool ParseInt(std::string_view s, int64_t* out) {
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), *out);
  return r.ec == std::errc() && r.ptr == s.data() + s.size();
}

// Days since 1970-01-01 of a proleptic Gregorian date (Howard Hinnant's days_from_civil).
inline int64_t DaysFromCivil(int64_t y, unsigned m, unsigned d) {
  y -= m <= 2;
  const int64_t era = (y >= 0 ? y : y - 399) / 400;
  const unsigned yoe = static_cast<unsigned>(y - era * 400);
  const unsigned doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const unsigned doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return era * 146097 + static_cast<int64_t>(doe) - 719468;
}

// Parses "YYYY-MM-DD[ T]HH:MM:SS[.frac][Z|+HH:MM|-HH:MM]" into Unix seconds.
inline bool ParseTimestamp(std::string_view s, double* out) {
  auto num = [&](size_t pos, size_t len, int64_t* v) {
    return pos + len <= s.size() && ParseInt(s.substr(pos, len), v);
  };
  int64_t y, mo, d, h, mi, sec;
  if (s.size() < 19 || !num(0, 4, &y) || s[4] != '-' || !num(5, 2, &mo) || s[7] != '-' ||
      !num(8, 2, &d) || (s[10] != ' ' && s[10] != 'T') || !num(11, 2, &h) || s[13] != ':' ||
      !num(14, 2, &mi) || s[16] != ':' || !num(17, 2, &sec)) {
    return false;
  }
  if (mo < 1 || mo > 12 || d < 1 || d > 31 || h < 0 || h > 23 || mi < 0 || mi > 59 || sec < 0 ||
      sec > 60) {
    return false;
  }
  size_t p = 19;
  double frac = 0.0;
  if (p < s.size() && s[p] == '.') {
    size_t q = p + 1;
    while (q < s.size() && s[q] >= '0' && s[q] <= '9') ++q;
    if (q == p + 1) return false;
    double f;
    if (!ParseDouble(s.substr(p, q - p), &f)) return false;  // ".979311" parses as 0.979311
    frac = f;
    p = q;
  }
  int64_t offset = 0;
  if (p < s.size()) {
    if (s[p] == 'Z' && p + 1 == s.size()) {
      // UTC
    } else if ((s[p] == '+' || s[p] == '-') && p + 6 == s.size() && s[p + 3] == ':') {
      int64_t oh, om;
      if (!num(p + 1, 2, &oh) || !num(p + 4, 2, &om)) return false;
      offset = (oh * 3600 + om * 60) * (s[p] == '-' ? -1 : 1);
    } else {
      return false;
    }
  }
  const int64_t days = DaysFromCivil(y, static_cast<unsigned>(mo), static_cast<unsigned>(d));
  *out = static_cast<double>(days * 86400 + h * 3600 + mi * 60 + sec - offset) + frac;
  return true;
}

// Debian's Abseil is built with its own string_view, distinct from std::string_view.
inline absl::string_view Av(std::string_view s) { return absl::string_view(s.data(), s.size()); }

// "file:line: what", the one form every reader reports a malformed row in.
inline absl::Status RowError(std::string_view file, int64_t line, std::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(Av(file), ":", line, ": ", Av(what)));
}

}  // namespace bandit::replay::internal

#endif  // REPLAY_LINE_READER_H_
