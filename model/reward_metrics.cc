// Reward-quality metrics (see reward_metrics.h).
#include "model/reward_metrics.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_format.h"

namespace reds {
namespace {

// Added to the product of standard deviations so a constant sequence gives
// rho = 0 instead of 0 / 0.
constexpr double kCorrelationEpsilon = 1e-10;

}  // namespace

absl::StatusOr<double> PearsonCorrelation(const std::vector<double>& a,
                                          const std::vector<double>& b) {
  if (a.size() != b.size()) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "PearsonCorrelation: sizes differ (%d vs %d)", a.size(), b.size()));
  }
  if (a.size() < 2) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "PearsonCorrelation: need at least 2 values, got %d", a.size()));
  }
  const double n = static_cast<double>(a.size());
  double mean_a = 0.0;
  double mean_b = 0.0;
  for (size_t i = 0; i < a.size(); ++i) {
    mean_a += a[i];
    mean_b += b[i];
  }
  mean_a /= n;
  mean_b /= n;
  // Population moments (divide by n, as numpy's default ddof = 0); the
  // denominator choice cancels in the ratio except for the epsilon.
  double cov = 0.0;
  double var_a = 0.0;
  double var_b = 0.0;
  for (size_t i = 0; i < a.size(); ++i) {
    const double da = a[i] - mean_a;
    const double db = b[i] - mean_b;
    cov += da * db;
    var_a += da * da;
    var_b += db * db;
  }
  cov /= n;
  var_a /= n;
  var_b /= n;
  const double rho = cov / (std::sqrt(var_a) * std::sqrt(var_b) + kCorrelationEpsilon);
  if (std::isnan(rho)) return rho;  // non-finite input: let the caller see it
  return std::clamp(rho, -1.0, 1.0);
}

absl::StatusOr<double> EpicDistance(const std::vector<double>& predicted,
                                    const std::vector<double>& truth) {
  absl::StatusOr<double> rho = PearsonCorrelation(predicted, truth);
  if (!rho.ok()) return rho.status();
  // rho is clamped to [-1, 1], so the radicand is in [0, 1].
  return std::sqrt(std::max(0.0, (1.0 - *rho) / 2.0));
}

double GroundTruthReward(int label, bool failed) {
  if (failed) return -1.0;
  return static_cast<double>(label) + 1.0;
}

double SubtaskPrecision(const std::vector<int>& predicted, const std::vector<int>& truth) {
  // Positions are taken from `truth`; a labelled position with no prediction
  // (predicted shorter than truth) counts as wrong.
  int labelled = 0;
  int correct = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    if (truth[i] < 0) continue;
    ++labelled;
    if (i < predicted.size() && predicted[i] == truth[i]) ++correct;
  }
  if (labelled == 0) return 0.0;
  return static_cast<double>(correct) / static_cast<double>(labelled);
}

namespace {

// Percentile q of values already sorted ascending.
double SortedPercentile(const std::vector<double>& values, double q) {
  if (values.empty() || std::isnan(q)) return std::numeric_limits<double>::quiet_NaN();
  q = std::clamp(q, 0.0, 100.0);
  // numpy's default ("linear"): position q/100 * (n - 1) in the sorted values,
  // interpolated between its two neighbours.
  const double pos = q / 100.0 * static_cast<double>(values.size() - 1);
  const size_t lo = static_cast<size_t>(std::floor(pos));
  const size_t hi = std::min(lo + 1, values.size() - 1);
  const double frac = pos - static_cast<double>(lo);
  return values[lo] + (values[hi] - values[lo]) * frac;
}

}  // namespace

double Percentile(std::vector<double> values, double q) {
  std::sort(values.begin(), values.end());
  return SortedPercentile(values, q);
}

std::vector<double> Percentiles(std::vector<double> values, const std::vector<double>& qs) {
  std::sort(values.begin(), values.end());
  std::vector<double> out;
  out.reserve(qs.size());
  for (double q : qs) out.push_back(SortedPercentile(values, q));
  return out;
}

double RocAuc(const std::vector<double>& positives, const std::vector<double>& negatives) {
  // Mann-Whitney: the share of (positive, negative) pairs ordered right, by
  // midranks over the pooled sorted scores.
  std::vector<std::pair<double, bool>> all;
  all.reserve(positives.size() + negatives.size());
  for (double v : positives) {
    if (!std::isnan(v)) all.emplace_back(v, true);
  }
  for (double v : negatives) {
    if (!std::isnan(v)) all.emplace_back(v, false);
  }
  const double n_pos = static_cast<double>(
      std::count_if(all.begin(), all.end(), [](const auto& e) { return e.second; }));
  const double n_neg = static_cast<double>(all.size()) - n_pos;
  if (n_pos == 0 || n_neg == 0) return std::numeric_limits<double>::quiet_NaN();
  std::sort(all.begin(), all.end(),
            [](const auto& a, const auto& b) { return a.first < b.first; });
  double positive_rank_sum = 0.0;
  for (size_t i = 0; i < all.size();) {
    size_t j = i;
    while (j < all.size() && all[j].first == all[i].first) ++j;
    const double midrank = 0.5 * static_cast<double>(i + 1 + j);  // ranks i+1 .. j
    for (size_t t = i; t < j; ++t) {
      if (all[t].second) positive_rank_sum += midrank;
    }
    i = j;
  }
  return (positive_rank_sum - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg);
}

}  // namespace reds
