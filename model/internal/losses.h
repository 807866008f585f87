// Internal: the REDS training losses in LibTorch (REDS_SPEC.md "Training
// objective"). Pure functions of tensors; autograd does the backward pass.
#ifndef REDS_MODEL_INTERNAL_LOSSES_H_
#define REDS_MODEL_INTERNAL_LOSSES_H_

#include <torch/torch.h>

namespace reds {

// EPIC loss: canonicalise predicted and true rewards by the mean over each
// element's canonical samples, then the Pearson distance over the batch:
// D = sqrt((1 - rho(C, c)) / 2), rho = cov / (sd_C * sd_c + 1e-10) <= 1.
// pred, truth: (B); pred_canon, truth_canon: (B, S). Returns a scalar.
torch::Tensor EpicLoss(const torch::Tensor& pred, const torch::Tensor& pred_canon,
                       const torch::Tensor& truth, const torch::Tensor& truth_canon);

// Pearson distance of two (B) vectors, as above, without canonicalisation.
torch::Tensor PearsonDistance(const torch::Tensor& a, const torch::Tensor& b);

// Progressive hinge: max(0, eps - (later - earlier)), summed over the batch
// (`sum`, the reference) or averaged. earlier, later: (B).
torch::Tensor ProgressiveLoss(const torch::Tensor& earlier, const torch::Tensor& later,
                              double epsilon, bool sum);

// Supervised contrastive loss (Khosla et al.): features (N, D) are
// L2-normalised, similarity = cos / tau; for anchor i the positives are the
// other items with labels[i]; self is excluded from the denominator;
// loss_i = -mean_{p in P(i)} log softmax_{a != i}(s_ia)[p], averaged over the
// anchors that have at least one positive (0 if none has). labels: (N) int64.
torch::Tensor SupConLoss(const torch::Tensor& features, const torch::Tensor& labels,
                         double temperature);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_LOSSES_H_
