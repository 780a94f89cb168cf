// bandit::Posterior::Decode (bandit/posterior.h, the little-endian format of bandit/wire.h) on
// arbitrary bytes, then the operations the server applies to a decoded (stored or imported)
// posterior.
//
// Input: [u8 ops][f64 time][f64 reward] then the encoding. ops bits: 1 Update at x = (1,..,1),
// 2 DiscountedTo(time), 4 Merge with itself, 8 Correct the update's reward.
// Checked: Decode never crashes and rejects what it cannot represent; a decoded posterior
// re-encodes to the same bytes (Decode(Encode(p)) == p, derived state not stored); scoring
// reads (Mean, Variance, StdDev, ResidualVariance) are defined on it and Variance >= 0.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>

#include <Eigen/Core>

#include "bandit/posterior.h"
#include "fuzz/fuzz_util.h"

namespace {

double F64(fuzz::Bytes& in) {
  const std::string_view b = in.Take(8);
  double v = 0.0;
  std::memcpy(&v, b.data(), b.size());
  return v;
}

// Every reading a policy takes of a posterior; none may crash, Variance never negative.
void Score(const bandit::Posterior& p) {
  const Eigen::VectorXd x = Eigen::VectorXd::Ones(p.dim());
  const double v = p.Variance(x);
  FUZZ_CHECK(!(v < 0.0));
  (void)p.Mean(x);
  (void)p.StdDev(x);
  (void)p.ResidualVariance(1.0);
  (void)p.Precision();
}

// Encode(Decode(bytes)) is the identity on the encoding of any decoded posterior.
void CheckRoundTrip(const bandit::Posterior& p) {
  const std::string enc = p.Encode();
  absl::StatusOr<bandit::Posterior> again = bandit::Posterior::Decode(enc);
  FUZZ_CHECK(again.ok());
  FUZZ_CHECK(again->Encode() == enc);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fuzz::Bytes in(data, size);
  const uint8_t ops = in.U8();
  const double time = F64(in);
  const double reward = F64(in);
  absl::StatusOr<bandit::Posterior> decoded = bandit::Posterior::Decode(in.Rest());
  if (!decoded.ok()) return 0;
  bandit::Posterior p = *std::move(decoded);
  // Keep the O(d^3) operations affordable: a decodable input of dimension d has ~4 d^2 bytes,
  // so libFuzzer's default max_len (4096) already bounds d to ~30.
  CheckRoundTrip(p);
  Score(p);
  const Eigen::VectorXd x = Eigen::VectorXd::Ones(p.dim());
  // The server only passes finite times and rewards (validated requests, clock readings).
  const bool finite = std::isfinite(time) && std::isfinite(reward);
  if ((ops & 1) && finite) {
    p.Update(x, reward, 1.0, time);
    Score(p);
    if (ops & 8) {
      p.Correct(x, reward, 0.0, 1.0, time);
      Score(p);
    }
  }
  if ((ops & 2) && std::isfinite(time)) Score(p.DiscountedTo(time));
  if (ops & 4) {
    bandit::Posterior q = p;
    q.Merge(p);
    Score(q);
  }
  return 0;
}
