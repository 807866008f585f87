// The training options by name (model/options.h): the list, the one
// "preset, then the options given" rule, `reds train`'s flags and the JSON
// of a job's recorded request.
#include "model/options.h"

#include <set>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace reds {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

// The three structs as one JSON document, for comparisons.
nlohmann::json AsJson(const TrainSetup& setup) {
  return {{"architecture", ToJson(setup.architecture)},
          {"train", ToJson(setup.train)},
          {"inference", ToJson(setup.inference)}};
}

TEST(TrainOptionsTest, NoOverridesIsThePreset) {
  for (const std::string preset : {"paper", "reference", "quick"}) {
    TrainSetup expected;
    ASSERT_TRUE(ApplyPreset(preset, &expected.architecture, &expected.train).ok());
    absl::StatusOr<TrainSetup> setup = ApplyTrainOverrides(preset, {});
    ASSERT_TRUE(setup.ok()) << setup.status();
    EXPECT_EQ(AsJson(*setup), AsJson(expected)) << preset;
  }
  EXPECT_EQ(ApplyTrainOverrides("fastest", {}).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(TrainOptionsTest, OptionsGivenOverrideThePreset) {
  absl::StatusOr<TrainSetup> setup =
      ApplyTrainOverrides("quick", {{"steps", "7"}, {"lr", "0.001"}, {"heads", "2"}, {"seed", "18446744073709551615"},
                                    {"cameras", "front,wrist"}, {"conv_channels", "8,16"},
                                    {"failure_head", "true"}, {"failure_reward", "honest"}});
  ASSERT_TRUE(setup.ok()) << setup.status();
  EXPECT_EQ(setup->train.steps, 7);
  EXPECT_EQ(setup->train.lr, 0.001);
  EXPECT_EQ(setup->architecture.heads, 2);
  EXPECT_EQ(setup->train.seed, 18446744073709551615u);
  EXPECT_THAT(setup->architecture.cameras, ElementsAre("front", "wrist"));
  EXPECT_THAT(setup->architecture.conv_channels, ElementsAre(8, 16));
  EXPECT_TRUE(setup->architecture.failure_head);
  EXPECT_EQ(setup->train.failure_reward, "honest");
  // The rest is the preset's (quick: 1 layer, a pool of 64, alternating).
  EXPECT_EQ(setup->architecture.layers, 1);
  EXPECT_EQ(setup->train.canonical_pool, 64);
  EXPECT_EQ(setup->train.schedule, "alternate");
}

TEST(TrainOptionsTest, AValueOfTheWrongTypeOrAnUnknownOptionIsRefusedByName) {
  struct Case {
    TrainOverrides overrides;
    std::string message;
  };
  for (const Case& c : std::vector<Case>{
           {{{"steps", "many"}}, "steps must be an integer, not 'many'"},
           {{{"batch_size", "3.5"}}, "batch_size must be an integer"},
           {{{"lr", "fast"}}, "lr must be a number"},
           {{{"seed", "-1"}}, "seed must be a non-negative integer"},
           {{{"failure_head", "maybe"}}, "failure_head must be true or false"},
           {{{"conv_channels", "8,x"}}, "conv_channels must be comma-separated integers"},
           {{{"method", "viper"}}, "method must be one of"},
           {{{"calibration", "vibes"}}, "calibration 'vibes' is not one of"},
           {{{"learning_rate", "1"}}, "unknown training option 'learning_rate'"},
       }) {
    absl::Status status = ApplyTrainOverrides("paper", c.overrides).status();
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.message;
    EXPECT_THAT(status.message(), HasSubstr(c.message));
  }
}

TEST(TrainOptionsTest, TheMethodComesLastAndTheCalibrationRuleFirst) {
  // The method fixes what it implies, whatever else was given.
  absl::StatusOr<TrainSetup> method =
      ApplyTrainOverrides("paper", {{"method", "no_progressive"}, {"use_progressive", "true"}});
  ASSERT_TRUE(method.ok()) << method.status();
  EXPECT_FALSE(method->train.use_progressive);
  EXPECT_EQ(method->train.method, "no_progressive");
  // The calibration rule sets the inference options that are not given.
  absl::StatusOr<TrainSetup> rule =
      ApplyTrainOverrides("paper", {{"calibration", "paper"}, {"failure_patience", "3"}});
  ASSERT_TRUE(rule.ok()) << rule.status();
  EXPECT_EQ(rule->inference.calibration, "fixed");
  EXPECT_EQ(rule->inference.failure_percentile, 75.0);
  EXPECT_EQ(rule->inference.failure_patience, 3);
}

TEST(TrainOptionsTest, WarmupStepsReplaceAPresetsFractionAndEmbedDimSetsTheTextWidth) {
  absl::StatusOr<TrainSetup> steps = ApplyTrainOverrides("reference", {{"warmup_steps", "20"}});
  ASSERT_TRUE(steps.ok()) << steps.status();
  EXPECT_EQ(steps->train.warmup_steps, 20);
  EXPECT_EQ(steps->train.warmup_fraction, 0.0);
  absl::StatusOr<TrainSetup> both =
      ApplyTrainOverrides("paper", {{"warmup_steps", "20"}, {"warmup_fraction", "0.2"}});
  ASSERT_TRUE(both.ok()) << both.status();
  EXPECT_EQ(both->train.warmup_fraction, 0.2);
  absl::StatusOr<TrainSetup> width = ApplyTrainOverrides("paper", {{"embed_dim", "32"}});
  ASSERT_TRUE(width.ok()) << width.status();
  EXPECT_EQ(width->architecture.embed_dim, 32);
  EXPECT_EQ(width->architecture.text_dim, 32);
}

TEST(TrainOptionsTest, GradClipIsAnOptionAndZeroTurnsClippingOff) {
  absl::StatusOr<TrainSetup> setup = ApplyTrainOverrides("quick", {{"grad_clip", "0.5"}});
  ASSERT_TRUE(setup.ok()) << setup.status();
  EXPECT_EQ(setup->train.grad_clip, 0.5);
  setup->train.grad_clip = 0;
  EXPECT_TRUE(Validate(setup->train).ok());
  setup->train.grad_clip = -1;
  absl::Status negative = Validate(setup->train);
  EXPECT_EQ(negative.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(negative.message(), HasSubstr("grad_clip must be >= 0"));
}

TEST(TrainOptionsTest, AnchorSamplingIsFramesOrSubtask) {
  absl::StatusOr<TrainSetup> setup = ApplyTrainOverrides("quick", {{"anchor_sampling", "subtask"}});
  ASSERT_TRUE(setup.ok()) << setup.status();
  EXPECT_EQ(setup->train.anchor_sampling, "subtask");
  EXPECT_EQ(TrainSetup().train.anchor_sampling, "frames");
  setup->train.anchor_sampling = "episodes";
  absl::Status bad = Validate(setup->train);
  EXPECT_EQ(bad.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.message(), HasSubstr("anchor_sampling must be frames or subtask"));
}

TEST(TrainOptionsTest, TrainPrecisionIsFp32OrBf16) {
  absl::StatusOr<TrainSetup> setup = ApplyTrainOverrides("quick", {{"train_precision", "bf16"}});
  ASSERT_TRUE(setup.ok()) << setup.status();
  EXPECT_EQ(setup->train.train_precision, "bf16");
  EXPECT_EQ(TrainSetup().train.train_precision, "fp32");
  setup->train.train_precision = "fp16";
  absl::Status bad = Validate(setup->train);
  EXPECT_EQ(bad.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.message(), HasSubstr("train_precision must be fp32 or bf16, not fp16"));
}

// Every option is named after its field, flags are unique, and each
// option's default text sets the default back.
TEST(TrainOptionsTest, EveryOptionIsAFieldOfItsStructAndItsDefaultReadsBack) {
  const TrainSetup defaults;
  const nlohmann::json fields = AsJson(defaults);
  std::set<std::string> names, flags;
  for (const TrainOption& option : TrainOptionList()) {
    EXPECT_TRUE(names.insert(option.name).second) << option.name;
    EXPECT_TRUE(flags.insert(option.flag).second) << option.flag;
    EXPECT_EQ(FindTrainOption(option.name), &option);
    EXPECT_FALSE(option.help.empty()) << option.name;
    const bool is_field = fields["architecture"].contains(option.name) ||
                          fields["train"].contains(option.name) ||
                          fields["inference"].contains(option.name);
    EXPECT_TRUE(is_field) << option.name << " is not a field of the option structs";
    if (option.name == "cameras") continue;  // its default is the data's
    TrainSetup setup;
    ASSERT_TRUE(option.set(option.get(defaults), &setup).ok()) << option.name;
    EXPECT_EQ(AsJson(setup), fields) << option.name;
  }
  EXPECT_EQ(FindTrainOption("batch"), nullptr);  // a flag, not a name
}

TEST(TrainOptionsTest, TakeTrainFlagsTakesTheOptionsInEveryFormAndLeavesTheRest) {
  std::vector<std::string> args = {"--data", "d", "--steps", "7", "--batch=4", "-lr", "3e-4",
                                   "--failure_head", "--notube", "--resume=false", "--out=m",
                                   "--steps", "8", "--", "--lr", "1"};
  absl::StatusOr<TrainOverrides> overrides = TakeTrainFlags(&args);
  ASSERT_TRUE(overrides.ok()) << overrides.status();
  EXPECT_EQ(*overrides, (TrainOverrides{{"steps", "8"},
                                        {"batch_size", "4"},
                                        {"lr", "3e-4"},
                                        {"failure_head", "true"},
                                        {"tube_augmentation", "false"},
                                        {"resume", "false"}}));
  EXPECT_THAT(args, ElementsAre("--data", "d", "--out=m", "--", "--lr", "1"));

  std::vector<std::string> missing = {"--out", "m", "--lr"};
  absl::Status status = TakeTrainFlags(&missing).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("--lr needs a value"));
  // --no only negates a boolean option.
  std::vector<std::string> nosteps = {"--nosteps"};
  ASSERT_TRUE(TakeTrainFlags(&nosteps).ok());
  EXPECT_THAT(nosteps, ElementsAre("--nosteps"));
}

TEST(TrainOptionsTest, OverridesAsJsonHaveTheirTypesAndReadBack) {
  const TrainOverrides overrides = {{"steps", "7"},        {"lr", "0.0003"},   {"failure_head", "true"},
                                    {"cameras", "a,b"},    {"method", "reds"}, {"seed", "5"},
                                    {"conv_channels", "8,16"}};
  const nlohmann::json json = TrainOverridesToJson(overrides);
  EXPECT_EQ(json, nlohmann::json::parse(R"({"steps": 7, "lr": 0.0003, "failure_head": true,
      "cameras": ["a", "b"], "method": "reds", "seed": 5, "conv_channels": [8, 16]})"));
  absl::StatusOr<TrainOverrides> back = TrainOverridesFromJson(json);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(*back, overrides);
  // Text that is not of the option's type stays text (the job then fails on it).
  EXPECT_EQ(TrainOverridesToJson({{"steps", "many"}}), nlohmann::json::parse(R"({"steps": "many"})"));
  EXPECT_EQ(TrainOverridesFromJson(nlohmann::json::parse(R"({"steps": null})")).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(TrainOverridesFromJson(nlohmann::json::array()).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace reds
