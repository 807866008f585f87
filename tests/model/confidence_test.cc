// Tests for model/confidence.h: novelty against the nearest references of
// the subtask, confidence as the held-out share at least as novel, fitting
// (seeded choice, held-out or left-out calibration, the pool), the file
// format and its errors; and RocAuc (model/metrics.h).
#include "model/confidence.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "gtest/gtest.h"
#include "model/reward_metrics.h"

namespace reds {
namespace {

constexpr int kDim = 8;

// A unit-ish vector along axis `axis`, jittered.
std::vector<float> Around(int axis, double jitter, std::mt19937_64* rng) {
  std::normal_distribution<float> noise(0.0f, static_cast<float>(jitter));
  std::vector<float> v(kDim);
  for (float& x : v) x = noise(*rng);
  v[static_cast<size_t>(axis)] += 1.0f;
  return v;
}

// Two subtasks: windows of subtask k lie around axis k.
ConfidenceFitTask TwoClusterTask(const std::string& name, int per_subtask, int held_out,
                                 uint64_t seed) {
  std::mt19937_64 rng(seed);
  ConfidenceFitTask task;
  task.task = name;
  task.num_subtasks = 2;
  for (int k = 0; k < 2; ++k) {
    for (int i = 0; i < per_subtask; ++i) {
      task.fit.push_back(Around(k, 0.05, &rng));
      task.fit_labels.push_back(k);
    }
    for (int i = 0; i < held_out; ++i) {
      task.held_out.push_back(Around(k, 0.05, &rng));
      task.held_out_subtasks.push_back(k);
    }
  }
  return task;
}

TEST(ConfidenceTest, FamiliarWindowsAreConfidentAndStrangeOnesAreNot) {
  ConfidenceOptions options;
  options.references = 16;
  auto model = FitConfidence({TwoClusterTask("t", 40, 30, 1)}, options);
  ASSERT_TRUE(model.ok()) << model.status();
  ASSERT_EQ(model->tasks().size(), 1u);
  const ConfidenceModel::Task& task = model->tasks()[0];
  EXPECT_EQ(task.source, "validation");
  EXPECT_EQ(task.held_out_windows, 60);
  ASSERT_EQ(task.references.size(), 2u);
  EXPECT_EQ(task.references[0].rows(), 16);  // at most `references` per subtask
  EXPECT_EQ(task.quantiles.size(), 101u);
  for (int r = 0; r < task.references[0].rows(); ++r) {
    EXPECT_NEAR(task.references[0].row(r).norm(), 1.0f, 1e-5f);
  }
  std::mt19937_64 rng(99);
  // A new window of subtask 0, compared with subtask 0: familiar.
  const std::vector<float> familiar = Around(0, 0.0, &rng);  // the cluster's centre
  const double near = model->Novelty(0, 0, familiar.data());
  EXPECT_LT(near, 0.02);
  EXPECT_GT(model->Confidence(0, near), 0.05);
  // The same window compared with subtask 1's references: far.
  const double wrong = model->Novelty(0, 1, familiar.data());
  EXPECT_GT(wrong, 0.5);
  EXPECT_EQ(model->Confidence(0, wrong), 0.0);
  // A window unlike every reference (axis 5): no confidence.
  const std::vector<float> strange = Around(5, 0.05, &rng);
  EXPECT_GT(model->Novelty(0, 0, strange.data()), 0.5);
  EXPECT_EQ(model->Confidence(0, model->Novelty(0, 0, strange.data())), 0.0);
  // Scale does not matter (cosines).
  std::vector<float> scaled = familiar;
  for (float& x : scaled) x *= 7.0f;
  EXPECT_NEAR(model->Novelty(0, 0, scaled.data()), near, 1e-6);
}

TEST(ConfidenceTest, ConfidenceIsTheHeldOutShareAtLeastAsNovel) {
  auto model = FitConfidence({TwoClusterTask("t", 40, 200, 2)}, ConfidenceOptions());
  ASSERT_TRUE(model.ok()) << model.status();
  const std::vector<double>& q = model->tasks()[0].quantiles;
  EXPECT_EQ(model->Confidence(0, q.front() - 1e-6), 1.0);
  EXPECT_EQ(model->Confidence(0, q.back()), 0.0);
  EXPECT_NEAR(model->Confidence(0, q[50]), 0.5, 1e-9);
  EXPECT_NEAR(model->Confidence(0, q[90]), 0.1, 1e-9);
  // Decreasing in the novelty.
  double last = 1.0;
  for (double n = q.front(); n <= q.back(); n += (q.back() - q.front()) / 50) {
    const double c = model->Confidence(0, n);
    EXPECT_LE(c, last + 1e-12) << n;
    last = c;
  }
  EXPECT_TRUE(std::isnan(model->Confidence(0, std::nan(""))));
}

TEST(ConfidenceTest, WithoutHeldOutWindowsAFifthOfTheTrainingWindowsCalibrates) {
  ConfidenceOptions options;
  options.references = 1000;
  auto model = FitConfidence({TwoClusterTask("t", 50, 0, 3)}, options);
  ASSERT_TRUE(model.ok()) << model.status();
  const ConfidenceModel::Task& task = model->tasks()[0];
  EXPECT_EQ(task.source, "training");
  EXPECT_EQ(task.references[0].rows(), 40);
  EXPECT_EQ(task.references[1].rows(), 40);
  EXPECT_EQ(task.held_out_windows, 20);
  EXPECT_EQ(task.quantiles.size(), 101u);
}

TEST(ConfidenceTest, TheSameSeedChoosesTheSameReferences) {
  ConfidenceOptions options;
  options.references = 8;
  options.seed = 5;
  auto a = FitConfidence({TwoClusterTask("t", 40, 5, 4)}, options);
  auto b = FitConfidence({TwoClusterTask("t", 40, 5, 4)}, options);
  options.seed = 6;
  auto c = FitConfidence({TwoClusterTask("t", 40, 5, 4)}, options);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  EXPECT_EQ(a->DataBytes(), b->DataBytes());
  EXPECT_NE(a->DataBytes(), c->DataBytes());
}

TEST(ConfidenceTest, UnknownInstructionsCompareWithEveryTasksReferences) {
  // Task a around axes 0 and 1, task b around axes 2 and 3.
  ConfidenceFitTask a = TwoClusterTask("a", 20, 10, 7);
  ConfidenceFitTask b = TwoClusterTask("b", 20, 10, 8);
  for (auto* list : {&b.fit, &b.held_out}) {
    for (std::vector<float>& v : *list) std::rotate(v.begin(), v.begin() + kDim - 2, v.end());
  }
  auto model = FitConfidence({a, b}, ConfidenceOptions());
  ASSERT_TRUE(model.ok()) << model.status();
  EXPECT_EQ(model->TaskIndex("b"), 1);
  EXPECT_EQ(model->TaskIndex("c"), -1);
  std::mt19937_64 rng(11);
  const std::vector<float> of_b = Around(3, 0.0, &rng);
  // Against task a's subtask 0: far; against the pool (task -1): near.
  EXPECT_GT(model->Novelty(0, 0, of_b.data()), 0.5);
  EXPECT_LT(model->Novelty(-1, 0, of_b.data()), 0.02);
  EXPECT_GT(model->Confidence(-1, model->Novelty(-1, 0, of_b.data())), 0.05);
}

TEST(ConfidenceTest, TheFileRoundTripsAndDamageIsReported) {
  auto model = FitConfidence({TwoClusterTask("t", 30, 10, 9)}, ConfidenceOptions());
  ASSERT_TRUE(model.ok()) << model.status();
  const nlohmann::json meta = model->MetadataJson("confidence.f32");
  const std::string bytes = model->DataBytes();
  EXPECT_EQ(bytes.size(), 60u * kDim * sizeof(float));
  auto back = ConfidenceModel::Parse(meta, bytes);
  ASSERT_TRUE(back.ok()) << back.status();
  std::mt19937_64 rng(12);
  const std::vector<float> v = Around(1, 0.1, &rng);
  EXPECT_EQ(back->Novelty(0, 1, v.data()), model->Novelty(0, 1, v.data()));
  EXPECT_EQ(back->Confidence(0, 0.01), model->Confidence(0, 0.01));
  EXPECT_EQ(back->Confidence(-1, 0.01), model->Confidence(-1, 0.01));

  EXPECT_EQ(ConfidenceModel::Parse(meta, bytes.substr(0, bytes.size() - 4)).status().code(),
            absl::StatusCode::kDataLoss);
  std::string nan_bytes = bytes;
  const float nan = std::nanf("");
  std::memcpy(nan_bytes.data(), &nan, sizeof(float));
  EXPECT_EQ(ConfidenceModel::Parse(meta, nan_bytes).status().code(), absl::StatusCode::kDataLoss);

  auto invalid = [&](const char* key, const nlohmann::json& value) {
    nlohmann::json bad = meta;
    bad[key] = value;
    return ConfidenceModel::Parse(bad, bytes).status().code();
  };
  EXPECT_EQ(invalid("dim", 3e34), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(invalid("dim", -1), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(invalid("neighbours", "three"), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(invalid("tasks", 5), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(invalid("pooled_quantiles", nlohmann::json::array({0.3, 0.1})),
            absl::StatusCode::kInvalidArgument);
  nlohmann::json bad = meta;
  bad["tasks"][0]["references"][0] = -3;
  EXPECT_EQ(ConfidenceModel::Parse(bad, bytes).status().code(), absl::StatusCode::kInvalidArgument);
  bad = meta;
  bad["tasks"][0]["references"][0] = 1e12;
  EXPECT_EQ(ConfidenceModel::Parse(bad, bytes).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ConfidenceModel::Parse(nlohmann::json::array(), bytes).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(ConfidenceTest, InconsistentWindowsAreInvalidArgument) {
  EXPECT_EQ(FitConfidence({}, ConfidenceOptions()).status().code(),
            absl::StatusCode::kInvalidArgument);
  ConfidenceFitTask task = TwoClusterTask("t", 5, 2, 10);
  task.fit[3].push_back(1.0f);  // one window wider
  EXPECT_EQ(FitConfidence({task}, ConfidenceOptions()).status().code(),
            absl::StatusCode::kInvalidArgument);
  task = TwoClusterTask("t", 5, 2, 10);
  task.fit_labels[0] = 2;  // only subtasks 0 and 1 exist
  EXPECT_EQ(FitConfidence({task}, ConfidenceOptions()).status().code(),
            absl::StatusCode::kInvalidArgument);
  task = TwoClusterTask("t", 5, 2, 10);
  task.held_out_subtasks.pop_back();
  EXPECT_EQ(FitConfidence({task}, ConfidenceOptions()).status().code(),
            absl::StatusCode::kInvalidArgument);
  ConfidenceOptions zero;
  zero.neighbours = 0;
  EXPECT_EQ(FitConfidence({TwoClusterTask("t", 5, 2, 10)}, zero).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(RocAucTest, CountsOrderedPairsWithTiesAsHalf) {
  EXPECT_EQ(RocAuc({0.9, 0.8}, {0.1, 0.2, 0.3}), 1.0);
  EXPECT_EQ(RocAuc({0.1, 0.2}, {0.8, 0.9}), 0.0);
  EXPECT_EQ(RocAuc({0.5, 0.5}, {0.5}), 0.5);
  // 3 positives x 2 negatives: pairs (0.9>0.4, 0.9>0.6, 0.5>0.4, 0.5<0.6, 0.6=0.6 half, 0.6>0.4).
  EXPECT_NEAR(RocAuc({0.9, 0.5, 0.6}, {0.4, 0.6}), 4.5 / 6.0, 1e-12);
  EXPECT_NEAR(RocAuc({0.9, std::nan("")}, {0.4}), 1.0, 1e-12);  // NaN skipped
  EXPECT_TRUE(std::isnan(RocAuc({}, {0.1})));
  EXPECT_TRUE(std::isnan(RocAuc({0.1}, {std::nan("")})));
}

}  // namespace
}  // namespace reds
