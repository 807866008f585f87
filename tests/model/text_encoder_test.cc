// The instruction encoder from TorchScript (ArchitectureOptions::text_encoder
// "torchscript"): CLIP's tokenizer over a small vocabulary written here, a
// text tower the test makes (an embedding table, the same interface as an
// exported CLIP encode_text), the end token's row of a token output, the
// projection to the model width, training with the tower frozen, and the
// tower and vocabulary travelling inside the artefact.
#include <torch/script.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "gtest/gtest.h"
#include "model/artefact.h"
#include "model/clip_tokenizer.h"
#include "model/evaluation.h"
#include "model/internal/model_io.h"
#include "model/internal/networks.h"
#include "model/reward_model.h"
#include "model/trainer.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using testutil::FreshTempDir;
using testutil::TinyArchitecture;

// A merges file in CLIP's format: a header line, then one merge per line.
std::string WriteVocab(const std::string& dir) {
  const std::string path = (fs::path(dir) / "vocab.txt").string();
  std::ofstream(path) << "#version: 0.2\nr o\nro b\nrob o\nrobo t</w>\na r\nar m</w>\n";
  return path;
}

// A text tower over the vocabulary's ids: (m, 77) -> (m, 77, width) rows of
// a random table (tokens = true), or their mean over the context (m, width).
std::string WriteTower(const std::string& dir, int vocab, int width, bool tokens) {
  torch::manual_seed(5);
  torch::jit::Module m("Text");
  m.register_parameter("table", torch::randn({vocab, width}), /*is_buffer=*/false);
  m.define(tokens ? "def forward(self, ids):\n    return torch.embedding(self.table, ids)\n"
                  : "def forward(self, ids):\n    return torch.embedding(self.table, ids).mean(1)\n");
  const std::string path = (fs::path(dir) / (tokens ? "tokens.pt" : "pooled.pt")).string();
  m.save(path);
  return path;
}

std::string ReadBytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

TEST(TorchScriptTextEncoderTest, TakesTheEndTokensRowOrThePooledOutput) {
  const std::string dir = FreshTempDir("text_tower");
  const std::string vocab = WriteVocab(dir);
  auto tokenizer = ClipTokenizer::Load(vocab);
  ASSERT_TRUE(tokenizer.ok()) << tokenizer.status();
  const int v = tokenizer->vocab_size();
  const std::vector<std::string> texts = {"a robot arm.", "Robot", "an arm grabbing the   handle!"};

  const std::string tokens_path = WriteTower(dir, v, 24, true);
  auto encoder = LoadTorchScriptTextEncoder(tokens_path, vocab);
  ASSERT_TRUE(encoder.ok()) << encoder.status();
  EXPECT_EQ((*encoder)->width(), 24);
  torch::Tensor e = (*encoder)->Embed(texts);
  ASSERT_EQ(e.sizes(), (std::vector<int64_t>{3, 24}));
  // The tower's table row of the end token: every text ends with the same
  // token, so all three rows equal table[end]; the pooled tower differs
  // between texts.
  torch::jit::Module loaded = torch::jit::load(tokens_path);
  torch::Tensor table = loaded.attr("table").toTensor();
  for (int i = 0; i < 3; ++i) {
    EXPECT_TRUE(torch::allclose(e[i], table[tokenizer->end_token()])) << i;
  }
  auto pooled = LoadTorchScriptTextEncoder(WriteTower(dir, v, 24, false), vocab);
  ASSERT_TRUE(pooled.ok()) << pooled.status();
  torch::Tensor p = (*pooled)->Embed(texts);
  ASSERT_EQ(p.sizes(), (std::vector<int64_t>{3, 24}));
  // The pooled tower averages the 77 rows of each text's ids.
  for (int i = 0; i < 3; ++i) {
    const ClipTokenizer::Tokens t = tokenizer->Tokenize(texts[static_cast<size_t>(i)]);
    torch::Tensor ids = torch::tensor(t.ids, torch::kInt64);
    EXPECT_TRUE(torch::allclose(p[i], table.index_select(0, ids).mean(0), 1e-5, 1e-6)) << i;
  }
  EXPECT_FALSE(torch::allclose(p[0], p[1]));
}

TEST(TorchScriptTextEncoderTest, BadFilesAndOutputsAreInvalidArgumentNamingTheFile) {
  const std::string dir = FreshTempDir("text_tower_bad");
  const std::string vocab = WriteVocab(dir);
  const std::string tower = WriteTower(dir, 600, 8, true);
  auto missing_vocab = LoadTorchScriptTextEncoder(tower, dir + "/none.txt");
  EXPECT_EQ(missing_vocab.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(missing_vocab.status().message().find("none.txt"), std::string::npos);
  auto missing_tower = LoadTorchScriptTextEncoder(dir + "/none.pt", vocab);
  EXPECT_EQ(missing_tower.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(missing_tower.status().message().find("none.pt"), std::string::npos);
  // A module returning a 4-D tensor.
  torch::jit::Module four("Four");
  four.define("def forward(self, ids):\n    return ids.view([ids.size(0), 7, 11, 1]).float()\n");
  const std::string four_path = (fs::path(dir) / "four.pt").string();
  four.save(four_path);
  EXPECT_EQ(LoadTorchScriptTextEncoder(four_path, vocab).status().code(),
            absl::StatusCode::kInvalidArgument);
  // A tower whose table is smaller than the vocabulary fails on the probe.
  EXPECT_EQ(LoadTorchScriptTextEncoder(WriteTower(dir, 10, 8, true), vocab).status().code(),
            absl::StatusCode::kInvalidArgument);
  // Architecture validation: torchscript needs both files.
  ArchitectureOptions a = TinyArchitecture();
  a.text_encoder = "torchscript";
  a.text_encoder_path = tower;
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
  a.text_encoder = "clip";
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(TorchScriptTextEncoderTest, AModelTrainsServesAndReloadsWithTheTowerInsideItsArtefact) {
  const std::string dir = FreshTempDir("text_model");
  const std::string vocab = WriteVocab(dir);
  auto tokenizer = ClipTokenizer::Load(vocab);
  ASSERT_TRUE(tokenizer.ok());
  // Width 24 against the model's 32: a projection maps one to the other.
  const std::string tower = WriteTower(dir, tokenizer->vocab_size(), 24, false);
  const std::string tower_bytes = ReadBytes(tower);
  ArchitectureOptions arch = TinyArchitecture();
  arch.text_encoder = "torchscript";
  arch.text_encoder_path = tower;
  arch.text_vocab_path = vocab;
  auto net = BuildRedsNet(arch);
  ASSERT_TRUE(net.ok()) << net.status();
  EXPECT_EQ((*net)->options().text_dim, 24);
  // The tower is frozen: none of its parameters is trained.
  for (const auto& item : (*net)->named_parameters()) {
    EXPECT_EQ(item.key().find("table"), std::string::npos) << item.key();
  }
  EXPECT_EQ((*net)->SubtaskEmbeddings((*net)->TextFeatures({"a robot arm."})).size(1), arch.embed_dim);

  testutil::ColourDataOptions o;
  o.episodes = 6;
  o.steps = 12;
  const std::string data_dir = (fs::path(dir) / "data").string();
  ASSERT_TRUE(testutil::WriteColourDataset(data_dir, o).ok());
  auto data = testutil::OpenOrDie(data_dir);
  TrainOptions t = testutil::ColourTrainOptions(4);
  const std::string out = (fs::path(dir) / "model").string();
  auto trained = Train(*data, arch, t, InferenceOptions(), out, nullptr);
  ASSERT_TRUE(trained.ok()) << trained.status();

  // The artefact holds both files byte for byte and names them relatively.
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->architecture.text_encoder, "torchscript");
  EXPECT_EQ(manifest->architecture.text_encoder_path, "text_encoder.pt");
  EXPECT_EQ(manifest->architecture.text_vocab_path, "text_vocab.bpe");
  EXPECT_EQ(manifest->architecture.text_dim, 24);
  EXPECT_EQ(ReadBytes(out + "/text_encoder.pt"), tower_bytes);
  EXPECT_EQ(ReadBytes(out + "/text_vocab.bpe"), ReadBytes(vocab));

  // Moved elsewhere, with the originals gone, it loads and scores as before;
  // a fine-tuning from it and a recalibration keep the files.
  auto model = RewardModel::Load(out);
  ASSERT_TRUE(model.ok()) << model.status();
  auto before = ScoreDatasetEpisode(**model, data->episode(0));
  ASSERT_TRUE(before.ok()) << before.status();
  const std::string moved = (fs::path(FreshTempDir("text_model_moved")) / "model").string();
  fs::copy(out, moved, fs::copy_options::recursive);
  fs::remove(tower);
  fs::remove(vocab);
  auto again = RewardModel::Load(moved);
  ASSERT_TRUE(again.ok()) << again.status();
  auto after = ScoreDatasetEpisode(**again, data->episode(0));
  ASSERT_TRUE(after.ok()) << after.status();
  ASSERT_EQ(after->size(), before->size());
  for (size_t i = 0; i < after->size(); ++i) {
    EXPECT_NEAR((*after)[i].reward, (*before)[i].reward, 1e-6) << i;
    EXPECT_EQ((*after)[i].subtask, (*before)[i].subtask) << i;
  }
  // New instructions are embedded by the tower at serving time.
  auto subtasks = (*again)->MakeSubtasks({"a robot arm.", "robot"});
  ASSERT_TRUE(subtasks.ok()) << subtasks.status();
  TrainOptions fine = testutil::ColourTrainOptions(2);
  fine.init_model = moved;
  const std::string tuned = (fs::path(FreshTempDir("text_model_tuned")) / "model").string();
  auto tuned_result = Train(*data, TinyArchitecture(), fine, InferenceOptions(), tuned, nullptr);
  ASSERT_TRUE(tuned_result.ok()) << tuned_result.status();
  EXPECT_EQ(ReadBytes(tuned + "/text_encoder.pt"), tower_bytes);
  EXPECT_TRUE(RewardModel::Load(tuned).ok());
}

}  // namespace
}  // namespace reds
