// Reward-quality metrics (how good a learned reward is; the server's
// Prometheus counters are server/metrics.h): the EPIC (Pearson) distance
// between two reward sequences, subtask-identification precision,
// percentiles and ROC-AUC. Pure functions, thread-safe.
#ifndef REDS_MODEL_REWARD_METRICS_H_
#define REDS_MODEL_REWARD_METRICS_H_

#include <vector>

#include "absl/status/statusor.h"

namespace reds {

// Pearson correlation rho(a, b) = cov / (sd_a * sd_b + 1e-10), clamped to
// [-1, 1]. INVALID_ARGUMENT if the sizes differ or are < 2.
absl::StatusOr<double> PearsonCorrelation(const std::vector<double>& a,
                                          const std::vector<double>& b);

// EPIC distance of two state-only rewards evaluated on the same states:
// D = sqrt((1 - rho) / 2) in [0, 1]. Canonicalising a state-only reward
// subtracts a constant, which leaves rho unchanged. D(aR + b, R) = 0 for
// a > 0; D(-R, R) = 1. Same errors as PearsonCorrelation.
absl::StatusOr<double> EpicDistance(const std::vector<double>& predicted,
                                    const std::vector<double>& truth);

// Ground-truth reward of the segmentation: label + 1, or -1 in a failure
// phase.
double GroundTruthReward(int label, bool failed);

// Fraction of positions where predicted[i] == truth[i], over positions whose
// truth is >= 0 (unlabelled ones are skipped). 0 positions -> 0.
double SubtaskPrecision(const std::vector<int>& predicted, const std::vector<int>& truth);

// Linear-interpolated percentile (q in [0, 100]) of `values`; NaN if empty.
double Percentile(std::vector<double> values, double q);
// Percentile(values, q) for every q of `qs`, sorting `values` once.
std::vector<double> Percentiles(std::vector<double> values, const std::vector<double>& qs);

// ROC-AUC of a score separating positives from negatives (higher = more
// positive; ties count one half; NaN values are skipped); NaN when either
// list has no number.
double RocAuc(const std::vector<double>& positives, const std::vector<double>& negatives);

}  // namespace reds

#endif  // REDS_MODEL_REWARD_METRICS_H_
