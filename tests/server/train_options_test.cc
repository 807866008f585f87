// The Train RPC's options (server/rpc/conversions.h TrainRequestFromProto)
// against the one list of training options (model/options.h): every field
// of reds.v1.TrainingOptions is an option or a part of the request, and a
// request resolves to the options `reds train` resolves the same flags to.
#include <algorithm>
#include <iterator>
#include <string>
#include <vector>

#include "absl/strings/str_split.h"
#include "gmock/gmock.h"
#include "google/protobuf/descriptor.h"
#include "gtest/gtest.h"
#include "model/options.h"
#include "reds/v1/reward.pb.h"
#include "server/rpc/conversions.h"

namespace reds {
namespace {

using google::protobuf::FieldDescriptor;
using ::testing::IsEmpty;

bool IsRequestField(const std::string& name) {
  return std::find(std::begin(kTrainRequestFields), std::end(kTrainRequestFields), name) !=
         std::end(kTrainRequestFields);
}

// The option kind a TrainingOptions field of this type converts to.
OptionKind KindOfField(const FieldDescriptor& field) {
  if (field.is_repeated()) {
    return field.cpp_type() == FieldDescriptor::CPPTYPE_STRING ? OptionKind::kStringList
                                                               : OptionKind::kIntList;
  }
  switch (field.cpp_type()) {
    case FieldDescriptor::CPPTYPE_INT32: return OptionKind::kInt;
    case FieldDescriptor::CPPTYPE_UINT64: return OptionKind::kUint64;
    case FieldDescriptor::CPPTYPE_DOUBLE: return OptionKind::kDouble;
    case FieldDescriptor::CPPTYPE_BOOL: return OptionKind::kBool;
    default: return OptionKind::kString;
  }
}

TEST(TrainOptionsRpcTest, EveryFieldIsAnOptionOfItsKindOrAPartOfTheRequest) {
  const google::protobuf::Descriptor* message = v1::TrainingOptions::descriptor();
  for (int i = 0; i < message->field_count(); ++i) {
    const FieldDescriptor& field = *message->field(i);
    if (IsRequestField(field.name())) continue;
    const TrainOption* option = FindTrainOption(field.name());
    ASSERT_NE(option, nullptr) << "TrainingOptions." << field.name() << " is no training option";
    EXPECT_EQ(KindOfField(field), option->kind) << field.name();
    EXPECT_FALSE(option->local_path) << field.name() << " names a path of the server";
    // A singular field needs presence, or a value equal to the default
    // could not override a preset.
    EXPECT_TRUE(field.is_repeated() || field.has_presence()) << field.name() << " is not optional";
  }
}

TEST(TrainOptionsRpcTest, UnsetFieldsStayUnset) {
  v1::TrainRequest request;
  request.set_model("m");
  request.add_datasets("d");
  TrainJobRequest r = TrainRequestFromProto(request);
  EXPECT_EQ(r.preset, "quick");
  EXPECT_THAT(r.overrides, IsEmpty());
  EXPECT_FALSE(r.encoder_file.has_value());
  // Set to the type's default is still given (proto3 optional).
  request.mutable_options()->set_patience(0);
  request.mutable_options()->set_failure_head(false);
  r = TrainRequestFromProto(request);
  EXPECT_EQ(r.overrides, (TrainOverrides{{"patience", "0"}, {"failure_head", "false"}}));
}

nlohmann::json AsJson(const TrainSetup& setup) {
  return {{"architecture", ToJson(setup.architecture)},
          {"train", ToJson(setup.train)},
          {"inference", ToJson(setup.inference)}};
}

// `reds train` takes its flags with TakeTrainFlags and resolves them with
// ApplyTrainOverrides; the Train RPC converts the request and resolves it
// with the same function (Lifecycle::ResolveTrainOptions, which then adds
// the data's frame size and the server's own settings, as `reds train`
// adds the data's).
TEST(TrainOptionsRpcTest, TheCliAndTheRpcResolveTheSameOptionsIdentically) {
  const std::string flags =
      "--steps 7 --batch=4 --lr 0.0003 --seed 9 --cameras front,wrist --failure_reward honest "
      "--failure_ranking 0.5 --val_fraction 0.25 --eval_every 3 --patience 2 --calibration paper "
      "--schedule sum --canonical_pool 16 --shift_pad 2 --color_jitter 0.2 --window 3 "
      "--failure_contrastive off --failure_head --failure_signal head --encoder conv "
      "--encoder_input_size 96 --encoder_normalisation none --encoder_pooling cls "
      "--method no_transformer --failure_onset peak --grad_clip 0.5 --anchor_sampling subtask "
      "--train_precision bf16";
  std::vector<std::string> args = absl::StrSplit(flags, ' ');
  absl::StatusOr<TrainOverrides> cli_overrides = TakeTrainFlags(&args);
  ASSERT_TRUE(cli_overrides.ok()) << cli_overrides.status();
  EXPECT_THAT(args, IsEmpty());
  absl::StatusOr<TrainSetup> cli = ApplyTrainOverrides("quick", *cli_overrides);
  ASSERT_TRUE(cli.ok()) << cli.status();

  v1::TrainRequest request;
  v1::TrainingOptions* o = request.mutable_options();
  o->set_preset("quick");
  o->set_steps(7);
  o->set_batch_size(4);
  o->set_lr(3e-4);
  o->set_seed(9);
  o->add_cameras("front");
  o->add_cameras("wrist");
  o->set_failure_reward("honest");
  o->set_failure_ranking(0.5);
  o->set_val_fraction(0.25);
  o->set_eval_every(3);
  o->set_patience(2);
  o->set_calibration("paper");
  o->set_schedule("sum");
  o->set_canonical_pool(16);
  o->set_shift_pad(2);
  o->set_color_jitter(0.2);
  o->set_window(3);
  o->set_failure_contrastive("off");
  o->set_failure_head(true);
  o->set_failure_signal("head");
  o->set_encoder("conv");
  o->set_encoder_input_size(96);
  o->set_encoder_normalisation("none");
  o->set_encoder_pooling("cls");
  o->set_method("no_transformer");
  o->set_failure_onset("peak");
  o->set_grad_clip(0.5);
  o->set_anchor_sampling("subtask");
  o->set_train_precision("bf16");
  const TrainJobRequest r = TrainRequestFromProto(request);
  absl::StatusOr<TrainSetup> rpc = ApplyTrainOverrides(r.preset, r.overrides);
  ASSERT_TRUE(rpc.ok()) << rpc.status();

  EXPECT_EQ(AsJson(*rpc), AsJson(*cli));
  // And they are the options given (not two equal defaults).
  EXPECT_EQ(rpc->train.steps, 7);
  EXPECT_EQ(rpc->train.lr, 3e-4);
  EXPECT_EQ(rpc->train.color_jitter, 0.2);
  EXPECT_EQ(rpc->train.grad_clip, 0.5);
  EXPECT_EQ(rpc->train.anchor_sampling, "subtask");
  EXPECT_EQ(rpc->train.train_precision, "bf16");
  EXPECT_EQ(rpc->architecture.window, 3);
  EXPECT_FALSE(rpc->architecture.use_transformer);  // the method
  EXPECT_EQ(rpc->inference.failure_patience, 1);     // the paper rule
  EXPECT_EQ(rpc->inference.failure_signal, "head");  // given after the rule
  EXPECT_EQ(rpc->train.canonical_pool, 16);
  EXPECT_EQ(rpc->train.warmup_fraction, 0.1);        // the quick preset
}

}  // namespace
}  // namespace reds
