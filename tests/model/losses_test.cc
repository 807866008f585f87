// Tests for model/internal/losses.h: EPIC / Pearson distance, the progressive
// hinge and the supervised contrastive loss, on hand-computed cases.
#include "model/internal/losses.h"

#include <torch/torch.h>

#include <cmath>
#include <vector>

#include "gtest/gtest.h"

namespace reds {
namespace {

torch::Tensor T(const std::vector<float>& v) { return torch::tensor(v); }

double D(const torch::Tensor& t) { return t.item<double>(); }

bool AllFinite(const torch::Tensor& t) { return torch::isfinite(t).all().item<bool>(); }

// Plain-double Pearson distance, the definition of REDS_SPEC.md.
double PearsonDistanceRef(const std::vector<double>& a, const std::vector<double>& b) {
  const double n = static_cast<double>(a.size());
  double ma = 0, mb = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    ma += a[i] / n;
    mb += b[i] / n;
  }
  double cov = 0, va = 0, vb = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    cov += (a[i] - ma) * (b[i] - mb) / n;
    va += (a[i] - ma) * (a[i] - ma) / n;
    vb += (b[i] - mb) * (b[i] - mb) / n;
  }
  const double rho = std::min(1.0, cov / (std::sqrt(va) * std::sqrt(vb) + 1e-10));
  return std::sqrt((1 - rho) / 2);
}

// ---------------------------------------------------------------------------
// Pearson distance / EPIC loss.

TEST(PearsonDistanceTest, PositiveAffineTransformIsZero) {
  torch::Tensor r = T({0.3f, -1.2f, 2.5f, 0.0f, 1.1f, -0.4f});
  for (double a : {0.5, 1.0, 3.0}) {
    for (double b : {-2.0, 0.0, 7.0}) {
      // Float rounding leaves rho just below 1; the 1e-12 floor under the
      // sqrt also keeps D >= 1e-6.
      EXPECT_NEAR(D(PearsonDistance(r * a + b, r)), 0.0, 1e-3) << "a=" << a << " b=" << b;
    }
  }
}

TEST(PearsonDistanceTest, NegationIsOne) {
  torch::Tensor r = T({0.3f, -1.2f, 2.5f, 0.0f, 1.1f});
  EXPECT_NEAR(D(PearsonDistance(-r, r)), 1.0, 1e-5);
  EXPECT_NEAR(D(PearsonDistance(-2 * r + 5, r)), 1.0, 1e-5);
}

TEST(PearsonDistanceTest, HandComputedCase) {
  // a = [1, 2, 3], b = [1, 3, 2]: both means 2, deviations [-1, 0, 1] and
  // [-1, 1, 0]; cov = (1 + 0 + 0) / 3 = 1/3; sd_a = sd_b = sqrt(2/3);
  // rho = (1/3) / (2/3) = 0.5; D = sqrt((1 - 0.5) / 2) = sqrt(0.25) = 0.5.
  EXPECT_NEAR(D(PearsonDistance(T({1, 2, 3}), T({1, 3, 2}))), 0.5, 1e-6);
  // And symmetric.
  EXPECT_NEAR(D(PearsonDistance(T({1, 3, 2}), T({1, 2, 3}))), 0.5, 1e-6);
}

TEST(PearsonDistanceTest, MatchesDoubleReferenceOnRandomData) {
  torch::manual_seed(3);
  torch::Tensor a = torch::randn({17});
  torch::Tensor b = 0.3 * a + torch::randn({17});
  std::vector<double> av(a.data_ptr<float>(), a.data_ptr<float>() + 17);
  std::vector<double> bv(b.data_ptr<float>(), b.data_ptr<float>() + 17);
  EXPECT_NEAR(D(PearsonDistance(a, b)), PearsonDistanceRef(av, bv), 1e-5);
}

TEST(PearsonDistanceTest, ConstantInputGivesHalfCorrelationDistanceAndFiniteGradient) {
  // A constant prediction (e.g. a collapsed head) has sd 0: rho = 0 / 1e-10 = 0
  // and D = sqrt(1/2). The gradient must stay finite, or one such batch turns
  // every parameter into NaN after the optimiser step.
  torch::Tensor pred = torch::full({4}, 0.7f).requires_grad_(true);
  torch::Tensor loss = PearsonDistance(pred, T({1, 2, 3, 1}));
  EXPECT_NEAR(D(loss), std::sqrt(0.5), 1e-6);
  loss.backward();
  ASSERT_TRUE(pred.grad().defined());
  EXPECT_TRUE(AllFinite(pred.grad())) << pred.grad();
}

TEST(EpicLossTest, CanonicalisationChangesTheResultAsHandComputed) {
  // pred = [1, 2, 3] is perfectly correlated with truth = [1, 2, 3] (D ~ 0).
  // With canonical sample means [0, 0, 4] for the prediction and [0, 0, 0]
  // for the truth: C = [1, 2, -1], c = [1, 2, 3].
  //   mean C = 2/3, deviations [1/3, 4/3, -5/3]; c deviations [-1, 0, 1].
  //   cov = (-1/3 + 0 - 5/3) / 3 = -2/3
  //   var C = (1 + 16 + 25) / 9 / 3 = 14/9, sd C = sqrt(14)/3 = 1.247219
  //   sd c = sqrt(2/3) = 0.816497
  //   rho = (-2/3) / (1.247219 * 0.816497) = -0.654654
  //   D = sqrt((1 + 0.654654) / 2) = 0.909575
  torch::Tensor pred = T({1, 2, 3}), truth = T({1, 2, 3});
  torch::Tensor pred_canon = torch::tensor({{0.0f, 0.0f}, {-1.0f, 1.0f}, {3.0f, 5.0f}});  // means 0 0 4
  torch::Tensor truth_canon = torch::zeros({3, 2});
  EXPECT_NEAR(D(EpicLoss(pred, torch::zeros({3, 2}), truth, truth_canon)), 0.0, 1e-3);
  EXPECT_NEAR(D(EpicLoss(pred, pred_canon, truth, truth_canon)), 0.909575, 1e-5);
  EXPECT_NEAR(PearsonDistanceRef({1, 2, -1}, {1, 2, 3}), 0.909575, 1e-6);
}

TEST(EpicLossTest, CanonicalMeansOfTheTruthAreSubtracted) {
  // Truth canonical means [0, 3, 0] turn c = [1, 2, 3] into [1, -1, 3]:
  // D(pred=[1,2,3], [1,-1,3]) by the double reference.
  torch::Tensor truth_canon = torch::tensor({{0.0f, 0.0f, 0.0f}, {2.0f, 3.0f, 4.0f}, {0.0f, 0.0f, 0.0f}});
  const double expected = PearsonDistanceRef({1, 2, 3}, {1, -1, 3});
  EXPECT_GT(expected, 0.3);  // really differs from the uncanonicalised 0
  EXPECT_NEAR(D(EpicLoss(T({1, 2, 3}), torch::zeros({3, 3}), T({1, 2, 3}), truth_canon)), expected,
              1e-5);
}

TEST(EpicLossTest, SharedConstantCanonicalMeanDoesNotMatter) {
  // Subtracting the same constant from every element leaves rho unchanged.
  torch::Tensor pred = T({0.5f, -1.0f, 2.0f, 0.1f}), truth = T({1, 1, 3, 2});
  const double plain = D(PearsonDistance(pred, truth));
  EXPECT_NEAR(D(EpicLoss(pred, torch::full({4, 8}, 5.0f), truth, torch::full({4, 8}, -2.0f))), plain,
              1e-5);
}

TEST(EpicLossTest, GradientsAreFinite) {
  torch::manual_seed(1);
  torch::Tensor pred = torch::randn({8}, torch::requires_grad());
  torch::Tensor canon = torch::randn({8, 4}, torch::requires_grad());
  torch::Tensor loss = EpicLoss(pred, canon, torch::randint(1, 4, {8}).to(torch::kFloat32),
                                torch::randint(1, 4, {8, 4}).to(torch::kFloat32));
  loss.backward();
  ASSERT_TRUE(pred.grad().defined());
  ASSERT_TRUE(canon.grad().defined());
  EXPECT_TRUE(AllFinite(pred.grad()));
  EXPECT_TRUE(AllFinite(canon.grad()));
  EXPECT_GT(pred.grad().abs().sum().item<double>(), 0.0);
  EXPECT_GT(canon.grad().abs().sum().item<double>(), 0.0);
}

// ---------------------------------------------------------------------------
// Progressive hinge.

TEST(ProgressiveLossTest, HandComputedSumAndMean) {
  // later - earlier = [1, 0, -0.01]; eps = 0.05:
  // hinge = [max(0, 0.05 - 1), 0.05 - 0, 0.05 + 0.01] = [0, 0.05, 0.06];
  // sum = 0.11, mean = 0.11 / 3 = 0.036667.
  torch::Tensor earlier = T({0, 1, 2}), later = T({1, 1, 1.99f});
  EXPECT_NEAR(D(ProgressiveLoss(earlier, later, 0.05, /*sum=*/true)), 0.11, 1e-6);
  EXPECT_NEAR(D(ProgressiveLoss(earlier, later, 0.05, /*sum=*/false)), 0.11 / 3, 1e-6);
  // eps = 0.5: hinge = [0, 0.5, 0.51], sum 1.01.
  EXPECT_NEAR(D(ProgressiveLoss(earlier, later, 0.5, /*sum=*/true)), 1.01, 1e-6);
  // Enough progress everywhere: zero.
  EXPECT_EQ(D(ProgressiveLoss(T({0, 0}), T({1, 2}), 0.05, true)), 0.0);
}

TEST(ProgressiveLossTest, GradientPushesLaterUpAndEarlierDown) {
  torch::Tensor earlier = T({0.0f, 0.0f}).requires_grad_(true);
  torch::Tensor later = T({0.01f, 1.0f}).requires_grad_(true);
  ProgressiveLoss(earlier, later, 0.05, true).backward();
  // Element 0 is inside the margin: d/d later = -1, d/d earlier = +1.
  // Element 1 is past it: zero gradient.
  EXPECT_FLOAT_EQ(later.grad()[0].item<float>(), -1.0f);
  EXPECT_FLOAT_EQ(earlier.grad()[0].item<float>(), 1.0f);
  EXPECT_FLOAT_EQ(later.grad()[1].item<float>(), 0.0f);
  EXPECT_FLOAT_EQ(earlier.grad()[1].item<float>(), 0.0f);
}

// ---------------------------------------------------------------------------
// Supervised contrastive loss.

// Plain-double SupCon (Khosla et al.), as documented in losses.h.
double SupConRef(const std::vector<std::vector<double>>& f, const std::vector<int>& labels,
                 double tau) {
  const size_t n = f.size();
  std::vector<std::vector<double>> u = f;
  for (auto& v : u) {
    double norm = 0;
    for (double x : v) norm += x * x;
    norm = std::sqrt(norm);
    for (double& x : v) x /= norm;
  }
  double total = 0;
  int anchors = 0;
  for (size_t i = 0; i < n; ++i) {
    std::vector<double> s(n);
    double denom = 0;
    for (size_t a = 0; a < n; ++a) {
      double dot = 0;
      for (size_t d = 0; d < u[i].size(); ++d) dot += u[i][d] * u[a][d];
      s[a] = dot / tau;
      if (a != i) denom += std::exp(s[a]);
    }
    double sum = 0;
    int positives = 0;
    for (size_t p = 0; p < n; ++p) {
      if (p == i || labels[p] != labels[i]) continue;
      sum += s[p] - std::log(denom);
      ++positives;
    }
    if (positives == 0) continue;
    total += -sum / positives;
    ++anchors;
  }
  return anchors == 0 ? 0.0 : total / anchors;
}

TEST(SupConLossTest, HandComputedThreeItems) {
  // f0 = f1 = (1, 0) with label 0, f2 = (0, 1) with label 1, tau = 1.
  // Cosines: s01 = 1, s02 = s12 = 0. Anchor 0: denominator (self excluded)
  // e^1 + e^0 = e + 1, one positive (1): loss_0 = -(1 - log(e + 1))
  // = log(1 + e) - 1 = 1.313262 - 1 = 0.313262. Anchor 1: the same. Anchor 2
  // has no positive and is left out. Mean = 0.313262.
  torch::Tensor f = torch::tensor({{1.0f, 0.0f}, {1.0f, 0.0f}, {0.0f, 1.0f}});
  torch::Tensor labels = torch::tensor({0, 0, 1}, torch::kInt64);
  EXPECT_NEAR(D(SupConLoss(f, labels, 1.0)), std::log(1 + std::exp(1.0)) - 1, 1e-5);
  EXPECT_NEAR(std::log(1 + std::exp(1.0)) - 1, 0.313262, 1e-6);
  // tau = 0.5 doubles the similarities: log(e^2 + 1) - 2 = 0.126928.
  EXPECT_NEAR(D(SupConLoss(f, labels, 0.5)), 0.126928, 1e-5);
  // Features are L2-normalised: scaling an item changes nothing.
  torch::Tensor scaled = torch::tensor({{3.0f, 0.0f}, {0.5f, 0.0f}, {0.0f, 7.0f}});
  EXPECT_NEAR(D(SupConLoss(scaled, labels, 1.0)), 0.313262, 1e-5);
}

TEST(SupConLossTest, FourItemsMatchDoubleReference) {
  // Two classes of two; every anchor has exactly one positive.
  const std::vector<std::vector<double>> f = {{1, 0}, {0.6, 0.8}, {0, 1}, {-1, 0.2}};
  const std::vector<int> labels = {0, 0, 1, 1};
  torch::Tensor ft = torch::tensor({{1.0f, 0.0f}, {0.6f, 0.8f}, {0.0f, 1.0f}, {-1.0f, 0.2f}});
  torch::Tensor lt = torch::tensor({0, 0, 1, 1}, torch::kInt64);
  for (double tau : {0.1, 0.5, 1.0}) {
    const double expected = SupConRef(f, labels, tau);
    EXPECT_NEAR(D(SupConLoss(ft, lt, tau)), expected, 1e-4 * std::max(1.0, expected)) << tau;
  }
  // Spot check of the reference at tau = 1, anchor 0: s01 = 0.6,
  // s02 = 0, s03 = -1/sqrt(1.04) = -0.980581; loss_0 = -(0.6 - log(e^0.6 +
  // e^0 + e^-0.980581)) = log(1.822119 + 1 + 0.375131) - 0.6 = 0.562279.
  double s03 = -1 / std::sqrt(1.04);
  EXPECT_NEAR(std::log(std::exp(0.6) + 1 + std::exp(s03)) - 0.6, 0.562279, 1e-5);
}

TEST(SupConLossTest, NoPositivesGivesZeroAndAFiniteGradient) {
  torch::Tensor f = torch::randn({3, 4}, torch::requires_grad());
  torch::Tensor loss = SupConLoss(f, torch::tensor({0, 1, 2}, torch::kInt64), 0.1);
  EXPECT_EQ(D(loss), 0.0);
  loss.backward();
  ASSERT_TRUE(f.grad().defined());
  EXPECT_TRUE(AllFinite(f.grad()));
}

TEST(SupConLossTest, GradientsFlowAndAreFinite) {
  torch::manual_seed(2);
  torch::Tensor f = torch::randn({8, 6}, torch::requires_grad());
  torch::Tensor loss =
      SupConLoss(f, torch::tensor({0, 0, 1, 1, 2, 2, 0, 1}, torch::kInt64), 0.1);
  EXPECT_TRUE(std::isfinite(D(loss)));
  loss.backward();
  ASSERT_TRUE(f.grad().defined());
  EXPECT_TRUE(AllFinite(f.grad()));
  EXPECT_GT(f.grad().abs().sum().item<double>(), 0.0);
}

TEST(SupConLossTest, AlignedClassesScoreLowerThanMixedOnes) {
  torch::Tensor labels = torch::tensor({0, 0, 1, 1}, torch::kInt64);
  torch::Tensor aligned = torch::tensor({{1.0f, 0.0f}, {1.0f, 0.1f}, {0.0f, 1.0f}, {0.1f, 1.0f}});
  torch::Tensor mixed = torch::tensor({{1.0f, 0.0f}, {0.0f, 1.0f}, {1.0f, 0.1f}, {0.1f, 1.0f}});
  EXPECT_LT(D(SupConLoss(aligned, labels, 0.1)), D(SupConLoss(mixed, labels, 0.1)));
}

}  // namespace
}  // namespace reds
