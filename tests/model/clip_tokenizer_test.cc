// CLIP's byte-pair tokenizer on a small vocabulary written here. Ids by hand:
// the 256 byte symbols come first in CLIP's order ('!'..'~' = 0..93, so 'a' =
// 64, 'h' = 71; U+00A1..U+00AC = 94..105; U+00AE..U+00FF = 106..187; the
// other bytes 188..255), then the same with "</w>" (+256), then one id per
// merge from 512, then <|startoftext|> and <|endoftext|>.
#include "model/clip_tokenizer.h"

#include <unistd.h>
#include <zlib.h>

#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace reds {
namespace {

using ::testing::ElementsAre;

int Byte(char c) { return c - '!'; }               // printable ASCII
int Word(char c) { return 256 + Byte(c); }         // ...with "</w>"

// Merges: 0 "h e", 1 "l l", 2 "he ll", 3 "l o</w>" (never reached in
// "hello": "hell" wins first), 4 "c a".
ClipTokenizer Small() {
  auto t = ClipTokenizer::FromMerges(
      {{"h", "e"}, {"l", "l"}, {"he", "ll"}, {"l", "o</w>"}, {"c", "a"}});
  EXPECT_TRUE(t.ok()) << t.status();
  return *t;
}

TEST(ClipTokenizerTest, VocabularyLayoutFollowsClip) {
  const ClipTokenizer t = Small();
  EXPECT_EQ(t.vocab_size(), 512 + 5 + 2);
  EXPECT_EQ(t.start_token(), 517);
  EXPECT_EQ(t.end_token(), 518);
  EXPECT_EQ(t.merges(), 5);
}

TEST(ClipTokenizerTest, MergesByRank) {
  const ClipTokenizer t = Small();
  // h e l l o -> he l l o</w> -> he ll o</w> -> hell o</w>
  EXPECT_THAT(t.Encode("hello"), ElementsAre(512 + 2, Word('o')));
  // No merge applies: one id per byte, the last with </w>.
  EXPECT_THAT(t.Encode("world"),
              ElementsAre(Byte('w'), Byte('o'), Byte('r'), Byte('l'), Word('d')));
  EXPECT_THAT(t.Encode("cat"), ElementsAre(512 + 4, Word('t')));
}

TEST(ClipTokenizerTest, CleansCaseWhitespaceAndHtml) {
  EXPECT_EQ(ClipTokenizer::Clean("  Hello,\t\n  WORLD!!  "), "hello, world!!");
  EXPECT_EQ(ClipTokenizer::Clean("a &amp;amp; b &lt;3 &#65;&#x42;"), "a & b <3 ab");
  EXPECT_EQ(ClipTokenizer::Clean("&unknown; &#0;"), "&unknown; &#0;");
  const ClipTokenizer t = Small();
  // "hello" "," "world" "!!": punctuation runs are one pre-token.
  EXPECT_THAT(t.Encode("Hello,  WORLD!!"),
              ElementsAre(512 + 2, Word('o'), Word(','), Byte('w'), Byte('o'), Byte('r'),
                          Byte('l'), Word('d'), Byte('!'), Word('!')));
}

TEST(ClipTokenizerTest, ContractionsDigitsAndUnicode) {
  const ClipTokenizer t = Small();
  // "don" + "'t"
  EXPECT_THAT(t.Encode("don't"),
              ElementsAre(Byte('d'), Byte('o'), Word('n'), Byte('\''), Word('t')));
  // Digits are single tokens; "3x" splits into "3" and "x".
  EXPECT_THAT(t.Encode("42 3x"), ElementsAre(Word('4'), Word('2'), Word('3'), Word('x')));
  // "café": e-acute is two UTF-8 bytes, C3 A9, i.e. the symbols U+00C3 (id
  // 106 + 0xC3 - 0xAE = 127) and U+00A9 (94 + 0xA9 - 0xA1 = 102, + 256 as the
  // last one).
  EXPECT_THAT(t.Encode("Café"), ElementsAre(512 + 4, Byte('f'), 127, 256 + 102));
  // Upper-case non-ASCII letters are lower-cased: É -> é.
  EXPECT_EQ(t.Encode("CAFÉ"), t.Encode("café"));
  // A byte outside the printable set: the control character U+0001 is no
  // letter, number or space -> its own symbol (id 188 + 1 = 189 with </w>:
  // bytes 0..32 come first among the others).
  EXPECT_THAT(t.Encode(std::string("\x01")), ElementsAre(256 + 188 + 1));
}

TEST(ClipTokenizerTest, SpecialTokensAndContext) {
  const ClipTokenizer t = Small();
  EXPECT_THAT(t.Encode("<|endoftext|>"), ElementsAre(t.end_token()));
  ClipTokenizer::Tokens tokens = t.Tokenize("hello world", 12);
  EXPECT_THAT(tokens.ids, ElementsAre(t.start_token(), 514, Word('o'), Byte('w'), Byte('o'),
                                      Byte('r'), Byte('l'), Word('d'), t.end_token(), 0, 0, 0));
  EXPECT_EQ(tokens.end_index, 8);
  EXPECT_FALSE(tokens.truncated);
  // Too long: CLIP keeps the first context - 2 ids and ends with the end token.
  tokens = t.Tokenize("hello world", 5);
  EXPECT_THAT(tokens.ids, ElementsAre(t.start_token(), 514, Word('o'), Byte('w'), t.end_token()));
  EXPECT_EQ(tokens.end_index, 4);
  EXPECT_TRUE(tokens.truncated);
  EXPECT_EQ(t.Tokenize("").end_index, 1);
  EXPECT_EQ(t.Tokenize("").ids.size(), 77u);
}

class ClipTokenizerFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::path(::testing::TempDir()) /
           ("clip_tok_" + std::to_string(::getpid()));
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::filesystem::path dir_;
};

TEST_F(ClipTokenizerFileTest, LoadsGzipAndPlainMergesFiles) {
  const std::string merges = "#version: 0.2\nh e\nl l\nhe ll\nl o</w>\nc a\n";
  const std::string gz = (dir_ / "vocab.txt.gz").string();
  gzFile f = gzopen(gz.c_str(), "wb");
  ASSERT_NE(f, nullptr);
  gzwrite(f, merges.data(), static_cast<unsigned>(merges.size()));
  gzclose(f);
  const std::string plain = (dir_ / "vocab.txt").string();
  std::ofstream(plain) << merges;
  for (const std::string& path : {gz, plain}) {
    auto t = ClipTokenizer::Load(path);
    ASSERT_TRUE(t.ok()) << t.status();
    EXPECT_EQ(t->merges(), 5);
    EXPECT_EQ(t->Encode("hello"), Small().Encode("hello"));
  }
  // CLIP's cut: only the first max_merges merges count.
  auto cut = ClipTokenizer::Load(plain, 2);
  ASSERT_TRUE(cut.ok()) << cut.status();
  EXPECT_EQ(cut->merges(), 2);
  EXPECT_THAT(cut->Encode("hello"), ElementsAre(512, 513, Word('o')));
}

TEST_F(ClipTokenizerFileTest, MissingAndMalformedFilesAreClearErrors) {
  EXPECT_EQ(ClipTokenizer::Load((dir_ / "nope.gz").string()).status().code(),
            absl::StatusCode::kNotFound);
  const std::string bad = (dir_ / "bad.txt").string();
  std::ofstream(bad) << "#version\nh e\nthree symbols here\n";
  auto t = ClipTokenizer::Load(bad);
  EXPECT_EQ(t.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(t.status().message()), ::testing::HasSubstr("line 3"));
}

}  // namespace
}  // namespace reds
