#include "server/checkpoint.h"

#include <filesystem>
#include <system_error>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "bandit/absl_compat.h"

namespace server {
namespace {

namespace fs = std::filesystem;

// The parts of an absolute path, or why it is not one we accept.
absl::StatusOr<std::vector<std::string>> Parts(std::string_view path, std::string_view field) {
  auto bad = [&](std::string_view why) {
    return absl::InvalidArgumentError(
        absl::StrCat(bandit::Sv(field), " \"", bandit::Sv(path), "\" ", bandit::Sv(why)));
  };
  if (path.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(bandit::Sv(field), " must not be empty"));
  }
  if (path.find('\0') != std::string_view::npos) return bad("contains a NUL byte");
  if (path.front() != '/') return bad("must be an absolute path");
  std::vector<std::string> parts;
  for (size_t begin = 0; begin < path.size();) {
    size_t end = path.find('/', begin);
    if (end == std::string_view::npos) end = path.size();
    const std::string_view part = path.substr(begin, end - begin);
    begin = end + 1;
    if (part.empty()) continue;  // "//" or a trailing "/"
    if (part == "." || part == "..") return bad("must not contain \".\" or \"..\" parts");
    parts.emplace_back(part);
  }
  return parts;
}

std::string Join(const std::vector<std::string>& parts) {
  return absl::StrCat("/", absl::StrJoin(parts, "/"));
}

// Whether `inner` is `outer` or below it (both canonical paths).
bool Within(const fs::path& inner, const fs::path& outer) {
  auto i = inner.begin();
  for (auto o = outer.begin(); o != outer.end(); ++o, ++i) {
    if (i == inner.end() || *i != *o) return false;
  }
  return true;
}

absl::Status FsError(std::string_view what, const fs::path& p, const std::error_code& ec) {
  return absl::UnavailableError(absl::StrCat("checkpoint: ", bandit::Sv(what), " ", p.string(),
                                             ": ", ec.message()));
}

}  // namespace

absl::StatusOr<std::string> ResolveCheckpointDirectory(std::string_view root,
                                                       std::string_view requested,
                                                       std::string_view field) {
  if (root.empty()) {
    return absl::FailedPreconditionError(
        "checkpoints are off on this server: it has no checkpoint_root (config.checkpoint_root, "
        "--checkpoint_root)");
  }
  absl::StatusOr<std::vector<std::string>> parts = Parts(requested, field);
  if (!parts.ok()) return parts.status();
  absl::StatusOr<std::vector<std::string>> root_parts = Parts(root, "checkpoint_root");
  if (!root_parts.ok()) return root_parts.status();
  const std::string normal = Join(*parts);
  const bool inside =
      parts->size() > root_parts->size() &&
      std::equal(root_parts->begin(), root_parts->end(), parts->begin());
  if (!inside) {
    return absl::PermissionDeniedError(absl::StrCat(
        bandit::Sv(field), " \"", normal, "\" is not inside the server's checkpoint_root \"",
        Join(*root_parts), "\": checkpoints are written only there"));
  }
  return normal;
}

absl::Status ValidateCheckpointRoot(std::string_view root, std::string_view data_dir) {
  if (root.empty()) return absl::OkStatus();
  absl::StatusOr<std::vector<std::string>> parts = Parts(root, "config.checkpoint_root");
  if (!parts.ok()) return parts.status();
  const fs::path r(Join(*parts));
  const fs::path d = fs::absolute(fs::path(std::string(data_dir))).lexically_normal();
  const fs::path dn = d.has_filename() ? d : d.parent_path();
  if (Within(r, dn) || Within(dn, r)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config.checkpoint_root \"", r.string(), "\" must be beside config.data_dir \"",
        dn.string(), "\", neither inside it nor containing it (same file system, for hard links)"));
  }
  return absl::OkStatus();
}

absl::StatusOr<bandit::v1::CreateCheckpointResponse> CheckpointWriter::Create(
    const bandit::v1::CreateCheckpointRequest& req) {
  const std::string& root = c_->config.checkpoint_root();
  absl::StatusOr<std::string> dir = ResolveCheckpointDirectory(root, req.directory());
  if (!dir.ok()) return dir.status();

  // Through the file system: the root (created on first use) and the deepest ancestor of the
  // directory that exists, with links resolved, must agree.
  std::error_code ec;
  fs::create_directories(root, ec);
  if (ec) return FsError("cannot create checkpoint_root", root, ec);
  const fs::path real_root = fs::canonical(root, ec);
  if (ec) return FsError("cannot resolve checkpoint_root", root, ec);
  const fs::path target(*dir);
  if (fs::symlink_status(target, ec).type() != fs::file_type::not_found) {
    return absl::AlreadyExistsError(absl::StrCat("directory \"", *dir, "\" already exists"));
  }
  fs::path existing = target.parent_path();
  while (!fs::exists(existing, ec) && existing.has_relative_path()) existing = existing.parent_path();
  const fs::path real_existing = fs::canonical(existing, ec);
  if (ec) return FsError("cannot resolve", existing, ec);
  if (!Within(real_existing, real_root)) {
    return absl::PermissionDeniedError(absl::StrCat(
        "directory \"", *dir, "\" leads out of checkpoint_root \"", root,
        "\" through a symbolic link (", existing.string(), " is ", real_existing.string(), ")"));
  }
  // Written below the resolved ancestor, so nothing re-resolves a link on the way.
  const fs::path write_to = real_existing / target.lexically_relative(existing);
  fs::create_directories(write_to.parent_path(), ec);
  if (ec) return FsError("cannot create", write_to.parent_path(), ec);

  const int64_t start_us = c_->clock();
  absl::StatusOr<storage::CheckpointInfo> info;
  absl::Status held = c_->learner->RunExclusive([&] {
    info = c_->store->CreateCheckpoint(write_to.string());
    return info.status();
  });
  if (!held.ok()) {
    // The store's message names the path it wrote to; the client named another.
    return absl::Status(held.code(), absl::StrCat("directory \"", *dir, "\": ", held.message()));
  }
  const int64_t us = c_->clock() - start_us;
  bandit::v1::CreateCheckpointResponse resp;
  resp.set_directory(*dir);
  resp.set_learner_cursor(info->learner_cursor);
  resp.set_size_bytes(info->size_bytes);
  resp.set_files(info->files);
  resp.mutable_duration()->set_seconds(us / 1000000);
  resp.mutable_duration()->set_nanos(static_cast<int32_t>(us % 1000000) * 1000);
  return resp;
}

}  // namespace server
