#include "model/internal/losses.h"

#include <limits>

namespace reds {
namespace F = torch::nn::functional;

torch::Tensor PearsonDistance(const torch::Tensor& a, const torch::Tensor& b) {
  torch::Tensor ac = a - a.mean();
  torch::Tensor bc = b - b.mean();
  // Population moments, as the EPIC definition uses.
  torch::Tensor cov = (ac * bc).mean();
  torch::Tensor sd_a = ac.pow(2).mean().clamp_min(1e-20).sqrt();  // finite grad at sd 0
  torch::Tensor sd_b = bc.pow(2).mean().clamp_min(1e-20).sqrt();  // finite grad at sd 0
  torch::Tensor rho = (cov / (sd_a * sd_b + 1e-10)).clamp_max(1.0);
  // The clamp keeps sqrt's argument non-negative; its gradient at 0 is
  // avoided by a tiny floor.
  return ((1.0 - rho) / 2.0).clamp_min(1e-12).sqrt();
}

torch::Tensor EpicLoss(const torch::Tensor& pred, const torch::Tensor& pred_canon,
                       const torch::Tensor& truth, const torch::Tensor& truth_canon) {
  torch::Tensor c_pred = pred - pred_canon.mean(1);     // (B)
  torch::Tensor c_truth = truth - truth_canon.mean(1);  // (B)
  return PearsonDistance(c_pred, c_truth);
}

torch::Tensor ProgressiveLoss(const torch::Tensor& earlier, const torch::Tensor& later,
                              double epsilon, bool sum) {
  torch::Tensor hinge = torch::relu(epsilon - (later - earlier));
  return sum ? hinge.sum() : hinge.mean();
}

torch::Tensor SupConLoss(const torch::Tensor& features, const torch::Tensor& labels,
                         double temperature) {
  const int64_t n = features.size(0);
  torch::Tensor f = F::normalize(features, F::NormalizeFuncOptions().dim(1).eps(1e-8));
  torch::Tensor sim = torch::matmul(f, f.t()) / temperature;                 // (N, N)
  torch::Tensor self = torch::eye(n, torch::kBool);
  torch::Tensor logits = sim.masked_fill(self, -std::numeric_limits<float>::infinity());
  torch::Tensor log_prob = torch::log_softmax(logits, 1);                    // self -> -inf
  torch::Tensor positive = labels.unsqueeze(0).eq(labels.unsqueeze(1)).logical_and(
      self.logical_not());                                                   // (N, N)
  torch::Tensor pos_count = positive.sum(1);                                 // (N)
  torch::Tensor has_pos = pos_count.gt(0);
  if (!has_pos.any().item<bool>()) return features.sum() * 0.0;
  torch::Tensor pos_log = log_prob.masked_fill(positive.logical_not(), 0.0).sum(1);
  torch::Tensor per_anchor = -pos_log / pos_count.clamp_min(1).to(torch::kFloat32);
  return per_anchor.masked_select(has_pos).mean();
}

}  // namespace reds
