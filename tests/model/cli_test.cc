// Runs the built `reds` binary as a user would: every subcommand's normal
// path on a tiny synthetic dataset, and its usage errors.
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "tests/scratch_dir.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

struct CliRun {
  int code = -1;
  std::string output;  // stdout and stderr
};

CliRun Reds(const std::string& args) {
  const std::string command = absl::StrCat(REDS_BIN, " ", args, " 2>&1");
  CliRun run;
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return run;
  char buffer[4096];
  size_t n;
  while ((n = fread(buffer, 1, sizeof(buffer), pipe)) > 0) run.output.append(buffer, n);
  const int status = pclose(pipe);
  run.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return run;
}

std::string TempDir() {
  static const std::string* dir = new std::string(testing_dirs::ScratchDir("cli"));
  return *dir;
}

std::string WriteLines(const std::string& name, const std::vector<double>& values) {
  const std::string path = (fs::path(TempDir()) / name).string();
  std::ofstream f(path);
  for (double v : values) f << v << "\n";
  return path;
}

std::vector<std::string> Lines(const std::string& path) {
  std::ifstream f(path);
  std::vector<std::string> out;
  std::string line;
  while (std::getline(f, line)) out.push_back(line);
  return out;
}

TEST(RedsCliTest, EpicOfAnAffineCopyIsZeroAndOfTheNegationIsOne) {
  const std::string truth = WriteLines("truth.txt", {1, 2, 3, 5, 8});
  const std::string affine = WriteLines("affine.txt", {3, 5, 7, 11, 17});  // 2x + 1
  const std::string negated = WriteLines("negated.txt", {-1, -2, -3, -5, -8});
  CliRun a = Reds(absl::StrCat("epic --pred ", affine, " --truth ", truth));
  ASSERT_EQ(a.code, 0) << a.output;
  EXPECT_NEAR(std::stod(a.output), 0.0, 1e-4);
  CliRun b = Reds(absl::StrCat("epic --pred ", negated, " --truth ", truth));
  ASSERT_EQ(b.code, 0) << b.output;
  EXPECT_NEAR(std::stod(b.output), 1.0, 1e-6);
}

TEST(RedsCliTest, EpicRejectsColumnsOfDifferentLength) {
  const std::string a = WriteLines("three.txt", {1, 2, 3});
  const std::string b = WriteLines("two.txt", {1, 2});
  CliRun run = Reds(absl::StrCat("epic --pred ", a, " --truth ", b));
  EXPECT_EQ(run.code, 2) << run.output;
  EXPECT_THAT(run.output, HasSubstr("INVALID_ARGUMENT"));
}

TEST(RedsCliTest, SynthTrainEvalScoreRelabel) {
  const std::string dir = TempDir();
  const std::string data = dir + "/data", model = dir + "/model";
  ASSERT_EQ(Reds(absl::StrCat("synth --out ", data, " --episodes 4 --size 32 --seed 1")).code, 0);
  ASSERT_EQ(Reds(absl::StrCat("synth --out ", data, " --episodes 2 --size 32 --seed 50 --suboptimal")).code, 0);
  CliRun train = Reds(absl::StrCat("train --data ", data, " --out ", model,
                                " --preset quick --steps 4 --batch 4 --epic_samples 2 --canonical_pool 4"
                                " --embed_dim 32 --layers 1 --heads 2 --conv_channels 8,16 --log_every 2"
                                " --eval_every 4 --threads 1"));
  ASSERT_EQ(train.code, 0) << train.output;
  EXPECT_THAT(train.output, HasSubstr("step 4/4"));
  EXPECT_THAT(train.output, HasSubstr("ETA"));
  EXPECT_TRUE(fs::exists(model + "/manifest.json"));

  CliRun eval = Reds(absl::StrCat("eval --model ", model, " --data ", data));
  ASSERT_EQ(eval.code, 0) << eval.output;
  EXPECT_THAT(eval.output, HasSubstr("expert"));
  EXPECT_THAT(eval.output, HasSubstr("non-expert"));
  EXPECT_THAT(eval.output, HasSubstr("precision"));

  const std::string csv = dir + "/ep.csv", png = dir + "/ep.png";
  CliRun score = Reds(absl::StrCat("score --model ", model, " --episode ", data, "/ep_000000 --csv ", csv,
                                " --plot ", png));
  ASSERT_EQ(score.code, 0) << score.output;
  const std::vector<std::string> rows = Lines(csv);
  ASSERT_GE(rows.size(), 2u);
  EXPECT_THAT(rows[0], HasSubstr("step,reward,normalized_reward,subtask,true_subtask,similarity_0"));
  EXPECT_THAT(rows[0], HasSubstr(",similarity_2,reward_0,reward_1,reward_2,confidence,novelty"));
  const std::vector<std::string> cells = absl::StrSplit(rows[1], ',');
  // 3 subtasks: similarities, then rewards; then the confidence signal.
  ASSERT_EQ(cells.size(), 5u + 3u + 3u + 2u);
  double confidence = -1;
  ASSERT_TRUE(absl::SimpleAtod(cells[11], &confidence)) << rows[1];
  EXPECT_GE(confidence, 0.0);
  EXPECT_LE(confidence, 1.0);
  EXPECT_GT(fs::file_size(png), 1000u);

  CliRun relabel = Reds(absl::StrCat("relabel --model ", model, " --data ", data, " --out ", dir, "/relabelled"));
  ASSERT_EQ(relabel.code, 0) << relabel.output;
  EXPECT_TRUE(fs::exists(dir + "/relabelled/manifest.json"));

  // Two models' curves in one plot: each scaled by its range on the
  // reference episode, so on that episode every curve spans [0, 1].
  const std::string both = dir + "/both.csv", both_png = dir + "/both.png";
  CliRun compare = Reds(absl::StrCat("compare --models ", model, ",", model, " --names a,b --episode ",
                                     data, "/ep_000001 --reference_episode ", data,
                                     "/ep_000001 --plot ", both_png, " --csv ", both));
  ASSERT_EQ(compare.code, 0) << compare.output;
  EXPECT_GT(fs::file_size(both_png), 1000u);
  const std::vector<std::string> lines = Lines(both);
  ASSERT_GE(lines.size(), 3u);
  EXPECT_EQ(lines[0], "step,true_subtask,a,b");
  double lo = 1e9, hi = -1e9;
  for (size_t i = 1; i < lines.size(); ++i) {
    const std::vector<std::string> c = absl::StrSplit(lines[i], ',');
    ASSERT_EQ(c.size(), 4u) << lines[i];
    double a = 0, b = 0;
    ASSERT_TRUE(absl::SimpleAtod(c[2], &a) && absl::SimpleAtod(c[3], &b)) << lines[i];
    EXPECT_NEAR(a, b, 1e-6);  // the same model twice
    lo = std::min(lo, a);
    hi = std::max(hi, a);
  }
  EXPECT_NEAR(lo, 0.0, 1e-6);
  EXPECT_NEAR(hi, 1.0, 1e-6);
  CliRun mismatched = Reds(absl::StrCat("compare --models ", model, " --names a,b --episode ", data,
                                        "/ep_000000 --plot ", dir, "/x.png"));
  EXPECT_EQ(mismatched.code, 2) << mismatched.output;
  EXPECT_THAT(mismatched.output, HasSubstr("--names has 2 entries for 1 models"));
}

// A training option given as a flag (here --grad_clip) reaches the model's
// manifest; a bad value exits 2 with a message naming the option.
TEST(RedsCliTest, ATrainingOptionFlagReachesTheManifest) {
  const std::string dir = TempDir();
  const std::string data = dir + "/clip_data", model = dir + "/clipped";
  ASSERT_EQ(Reds(absl::StrCat("synth --out ", data, " --episodes 3 --size 32 --seed 2")).code, 0);
  const std::string train = absl::StrCat(
      "train --data ", data, " --out ", model,
      " --preset quick --steps 2 --batch 4 --epic_samples 2 --canonical_pool 4 --embed_dim 32"
      " --heads 2 --conv_channels 8,16 --eval_every 2 --threads 1");
  CliRun negative = Reds(train + " --grad_clip -1");
  EXPECT_EQ(negative.code, 2) << negative.output;
  EXPECT_THAT(negative.output, HasSubstr("grad_clip must be >= 0"));
  CliRun word = Reds(train + " --grad_clip=high");
  EXPECT_EQ(word.code, 2) << word.output;
  EXPECT_THAT(word.output, HasSubstr("grad_clip must be a number, not 'high'"));
  EXPECT_FALSE(fs::exists(model));

  CliRun run = Reds(train + " --grad_clip 0.5");
  ASSERT_EQ(run.code, 0) << run.output;
  std::ifstream manifest(model + "/manifest.json");
  const nlohmann::json json = nlohmann::json::parse(manifest, nullptr, false);
  ASSERT_FALSE(json.is_discarded());
  EXPECT_EQ(json["training"]["grad_clip"], 0.5);
  EXPECT_EQ(json["training"]["steps"], 2);
  CliRun help = Reds("train --help");
  EXPECT_THAT(help.output, HasSubstr("--grad_clip (default: \"1.0\")"));
}

TEST(RedsCliTest, UsageErrorsExitTwoWithAMessage) {
  CliRun missing = Reds("train --out /nonexistent-reds-out");
  EXPECT_EQ(missing.code, 2);
  EXPECT_THAT(missing.output, HasSubstr("--data is required"));
  CliRun unknown = Reds("frobnicate");
  EXPECT_EQ(unknown.code, 2);
  EXPECT_THAT(unknown.output, HasSubstr("unknown command"));
  CliRun preset = Reds(absl::StrCat("train --data ", TempDir(), "/data --out ", TempDir(), "/x --preset fast"));
  EXPECT_EQ(preset.code, 2) << preset.output;
  EXPECT_THAT(preset.output, HasSubstr("--preset: preset 'fast' is not one of paper, reference, quick"));
  CliRun help = Reds("score --help");
  EXPECT_EQ(help.code, 0);
  EXPECT_THAT(help.output, HasSubstr("--episode"));
  EXPECT_THAT(help.output, HasSubstr("--plot"));
}

TEST(RedsCliTest, MissingModelIsNotFound) {
  CliRun run = Reds(absl::StrCat("eval --model ", TempDir(), "/no-such-model --data ", TempDir()));
  EXPECT_EQ(run.code, 1) << run.output;
  EXPECT_THAT(run.output, HasSubstr("NOT_FOUND"));
}

// Removes the test's folder when the process ends.
class CleanUp : public ::testing::Environment {
 public:
  void TearDown() override { fs::remove_all(TempDir()); }
};
const auto* const kCleanUp = ::testing::AddGlobalTestEnvironment(new CleanUp);

}  // namespace
}  // namespace reds
