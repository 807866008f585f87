// CLIP's byte-pair tokenizer, for pre-trained text towers exported to
// TorchScript (docs/ENCODERS.md). It reads the merges file CLIP ships
// (`bpe_simple_vocab_16e6.txt.gz`: a header line, then one merge "a b" per
// line; gzip or plain text) and turns an instruction into the token ids the
// text tower takes: [start] + BPE ids + [end], padded with 0 to the context
// length (77 for CLIP).
//
// The text is cleaned as CLIP cleans it: HTML entities unescaped twice,
// whitespace runs collapsed to one space, stripped, lower-cased; then split
// with CLIP's pattern (the two special tokens, the English contractions 's
// 't 're 've 'm 'll 'd, runs of letters, single digits, runs of other
// non-space characters), each piece's UTF-8 bytes mapped to CLIP's printable
// byte alphabet and merged by rank. Unicode categories (letter, number, space)
// and lower-casing come from ICU. Differences from the Python original:
// `ftfy.fix_text` (mojibake repair) is not applied, HTML unescaping knows the
// numeric forms and the common named entities (amp, lt, gt, quot, apos,
// nbsp), and lower-casing maps one code point to one (simple case mapping).
//
// Thread safety: a ClipTokenizer is immutable after Load; Encode and
// Tokenize may be called from any thread.
#ifndef REDS_MODEL_CLIP_TOKENIZER_H_
#define REDS_MODEL_CLIP_TOKENIZER_H_

#include <cstdint>
#include <string>
#include <string_view>
#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"

namespace reds {

class ClipTokenizer {
 public:
  // CLIP uses the first 49152 - 256 - 2 merges of its file.
  static constexpr int kClipMerges = 49152 - 256 - 2;
  static constexpr int kClipContext = 77;

  // Reads a merges file (gzip or plain). NOT_FOUND if missing; DATA_LOSS for
  // an unreadable gzip or a malformed merge line (naming the line).
  static absl::StatusOr<ClipTokenizer> Load(const std::string& merges_path,
                                            int max_merges = kClipMerges);
  // From merges given directly (tests, embedded vocabularies).
  static absl::StatusOr<ClipTokenizer> FromMerges(
      const std::vector<std::pair<std::string, std::string>>& merges);

  // The cleaned text (unescape, whitespace, lower case) as UTF-8.
  static std::string Clean(std::string_view text);
  // BPE ids of `text` (cleaned first), without start and end tokens.
  std::vector<int> Encode(std::string_view text) const;

  struct Tokens {
    std::vector<int64_t> ids;  // (context) start, BPE ids, end, zeros
    int end_index = 0;         // position of the end token (its feature is the embedding)
    bool truncated = false;    // the text did not fit; the end token replaced the last id
  };
  Tokens Tokenize(std::string_view text, int context = kClipContext) const;

  int vocab_size() const { return static_cast<int>(vocab_.size()); }
  int start_token() const { return start_; }
  int end_token() const { return end_; }
  int merges() const { return static_cast<int>(ranks_.size()); }

 private:
  ClipTokenizer() = default;
  // Applies the merges to one pre-token (already in the byte alphabet).
  std::vector<std::string> Bpe(const std::string& token) const;

  std::vector<std::string> vocab_;                  // id -> symbol
  std::unordered_map<std::string, int> encoder_;    // symbol -> id
  std::unordered_map<std::string, int> ranks_;      // "a b" -> merge rank
  int start_ = 0, end_ = 0;
};

}  // namespace reds

#endif  // REDS_MODEL_CLIP_TOKENIZER_H_
