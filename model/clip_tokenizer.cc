#include "model/clip_tokenizer.h"

#include <zlib.h>

#include <algorithm>
#include <climits>
#include <cstdlib>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "unicode/uchar.h"
#include "unicode/utf8.h"

namespace reds {
namespace {

constexpr char kEndOfWord[] = "</w>";
constexpr char kStartText[] = "<|startoftext|>";
constexpr char kEndText[] = "<|endoftext|>";

// Code points of a UTF-8 string (invalid bytes become U+FFFD).
std::vector<UChar32> Decode(std::string_view text) {
  std::vector<UChar32> out;
  int32_t i = 0;
  const int32_t n = static_cast<int32_t>(text.size());
  const auto* s = reinterpret_cast<const uint8_t*>(text.data());
  while (i < n) {
    UChar32 c;
    U8_NEXT(s, i, n, c);
    out.push_back(c < 0 ? 0xFFFD : c);
  }
  return out;
}

void Append(UChar32 c, std::string* out) {
  uint8_t buffer[U8_MAX_LENGTH];
  int32_t length = 0;
  UBool error = false;
  U8_APPEND(buffer, length, U8_MAX_LENGTH, c, error);
  if (!error) out->append(reinterpret_cast<const char*>(buffer), static_cast<size_t>(length));
}

std::string Encode(const std::vector<UChar32>& cps, size_t begin, size_t end) {
  std::string out;
  for (size_t i = begin; i < end; ++i) Append(cps[i], &out);
  return out;
}

// Python's str.isspace(): the White_Space property plus the separators
// U+001C..U+001F.
bool IsSpace(UChar32 c) { return u_isUWhiteSpace(c) || (c >= 0x1c && c <= 0x1f); }
bool IsLetter(UChar32 c) {
  const int8_t type = u_charType(c);
  return type >= U_UPPERCASE_LETTER && type <= U_OTHER_LETTER;
}
bool IsNumber(UChar32 c) {
  const int8_t type = u_charType(c);
  return type == U_DECIMAL_DIGIT_NUMBER || type == U_LETTER_NUMBER || type == U_OTHER_NUMBER;
}

// One pass of HTML unescaping: &#NNN; &#xHH; and the common named entities.
std::string Unescape(std::string_view text) {
  static const std::pair<std::string_view, UChar32> kNamed[] = {
      {"amp", '&'}, {"lt", '<'}, {"gt", '>'}, {"quot", '"'}, {"apos", '\''}, {"nbsp", 0xA0}};
  std::string out;
  size_t i = 0;
  while (i < text.size()) {
    if (text[i] == '&') {
      const size_t semi = text.find(';', i + 1);
      if (semi != std::string_view::npos && semi - i <= 10) {
        const std::string_view name = text.substr(i + 1, semi - i - 1);
        UChar32 c = -1;
        if (name.size() > 1 && name[0] == '#') {
          const bool hex = name[1] == 'x' || name[1] == 'X';
          const std::string digits(name.substr(hex ? 2 : 1));
          char* end = nullptr;
          const long value = digits.empty() ? -1 : std::strtol(digits.c_str(), &end, hex ? 16 : 10);
          if (end != nullptr && *end == '\0' && value > 0 && value <= 0x10FFFF) {
            c = static_cast<UChar32>(value);
          }
        } else {
          for (const auto& [entity, value] : kNamed) {
            if (name == entity) c = value;
          }
        }
        if (c >= 0) {
          Append(c, &out);
          i = semi + 1;
          continue;
        }
      }
    }
    out.push_back(text[i]);
    ++i;
  }
  return out;
}

// CLIP's byte alphabet: printable Latin-1 bytes stand for themselves, the
// others for U+0100 + n, in this order.
std::vector<UChar32> ByteAlphabet() {
  std::vector<int> bytes;
  for (int b = '!'; b <= '~'; ++b) bytes.push_back(b);
  for (int b = 0xA1; b <= 0xAC; ++b) bytes.push_back(b);
  for (int b = 0xAE; b <= 0xFF; ++b) bytes.push_back(b);
  std::vector<UChar32> symbol(256, 0);
  std::vector<bool> printable(256, false);
  for (int b : bytes) {
    printable[b] = true;
    symbol[b] = b;
  }
  int n = 0;
  for (int b = 0; b < 256; ++b) {
    if (!printable[b]) symbol[b] = 256 + n++;
  }
  return symbol;
}

// The vocabulary order: the byte symbols in CLIP's order (printable first).
std::vector<int> ByteOrder() {
  std::vector<int> order;
  for (int b = '!'; b <= '~'; ++b) order.push_back(b);
  for (int b = 0xA1; b <= 0xAC; ++b) order.push_back(b);
  for (int b = 0xAE; b <= 0xFF; ++b) order.push_back(b);
  for (int b = 0; b < 256; ++b) {
    if (std::find(order.begin(), order.end(), b) == order.end()) order.push_back(b);
  }
  return order;
}

const std::vector<UChar32>& Alphabet() {
  static const std::vector<UChar32>* alphabet = new std::vector<UChar32>(ByteAlphabet());
  return *alphabet;
}

// The UTF-8 symbols (one per byte) of a pre-token's bytes.
std::vector<std::string> ByteSymbols(const std::string& piece) {
  std::vector<std::string> out;
  for (unsigned char b : piece) {
    std::string s;
    Append(Alphabet()[b], &s);
    out.push_back(std::move(s));
  }
  return out;
}

// CLIP's pre-tokenizer on cleaned text.
std::vector<std::string> PreTokens(const std::string& cleaned) {
  static const char* const kContractions[] = {"'s", "'t", "'re", "'ve", "'m", "'ll", "'d"};
  const std::vector<UChar32> cps = Decode(cleaned);
  std::vector<std::string> out;
  size_t i = 0;
  const auto starts_with = [&](std::string_view ascii) {
    if (i + ascii.size() > cps.size()) return false;
    for (size_t k = 0; k < ascii.size(); ++k) {
      if (u_tolower(cps[i + k]) != static_cast<unsigned char>(ascii[k])) return false;
    }
    return true;
  };
  while (i < cps.size()) {
    bool matched = false;
    for (std::string_view special : {std::string_view(kStartText), std::string_view(kEndText)}) {
      if (starts_with(special)) {
        out.push_back(Encode(cps, i, i + special.size()));
        i += special.size();
        matched = true;
        break;
      }
    }
    if (matched) continue;
    for (const char* c : kContractions) {
      const std::string_view contraction(c);
      if (starts_with(contraction)) {
        out.push_back(Encode(cps, i, i + contraction.size()));
        i += contraction.size();
        matched = true;
        break;
      }
    }
    if (matched) continue;
    const UChar32 c = cps[i];
    size_t j = i + 1;
    if (IsLetter(c)) {
      while (j < cps.size() && IsLetter(cps[j])) ++j;
    } else if (IsNumber(c)) {
      // one digit per token
    } else if (!IsSpace(c)) {
      while (j < cps.size() && !IsSpace(cps[j]) && !IsLetter(cps[j]) && !IsNumber(cps[j])) ++j;
    } else {
      ++i;  // whitespace separates, it is no token
      continue;
    }
    out.push_back(Encode(cps, i, j));
    i = j;
  }
  return out;
}

absl::StatusOr<std::string> ReadMaybeGzip(const std::string& path) {
  if (!std::filesystem::exists(path)) {
    return absl::NotFoundError(absl::StrCat("no tokenizer merges file at ", path));
  }
  gzFile file = gzopen(path.c_str(), "rb");  // reads plain files unchanged
  if (file == nullptr) return absl::DataLossError(absl::StrCat("cannot open ", path));
  std::string out;
  char buffer[1 << 16];
  int n;
  while ((n = gzread(file, buffer, sizeof(buffer))) > 0) out.append(buffer, static_cast<size_t>(n));
  int error = Z_OK;
  const char* message = gzerror(file, &error);
  const bool failed = n < 0 || (error != Z_OK && error != Z_STREAM_END);
  const std::string what = failed ? message : "";
  gzclose(file);
  if (failed) return absl::DataLossError(absl::StrCat("cannot read ", path, ": ", what));
  return out;
}

}  // namespace

absl::StatusOr<ClipTokenizer> ClipTokenizer::FromMerges(
    const std::vector<std::pair<std::string, std::string>>& merges) {
  ClipTokenizer t;
  const std::vector<int> order = ByteOrder();
  for (int b : order) {
    std::string s;
    Append(Alphabet()[b], &s);
    t.vocab_.push_back(s);
  }
  for (int b : order) {
    std::string s;
    Append(Alphabet()[b], &s);
    t.vocab_.push_back(s + kEndOfWord);
  }
  for (size_t k = 0; k < merges.size(); ++k) {
    const auto& [a, b] = merges[k];
    if (a.empty() || b.empty()) {
      return absl::InvalidArgumentError(absl::StrCat("merge ", k, " has an empty side"));
    }
    t.ranks_.emplace(absl::StrCat(a, " ", b), static_cast<int>(k));
    t.vocab_.push_back(a + b);
  }
  t.vocab_.push_back(kStartText);
  t.vocab_.push_back(kEndText);
  for (size_t id = 0; id < t.vocab_.size(); ++id) {
    t.encoder_.emplace(t.vocab_[id], static_cast<int>(id));  // first id wins on duplicates
  }
  t.start_ = t.encoder_.at(kStartText);
  t.end_ = t.encoder_.at(kEndText);
  return t;
}

absl::StatusOr<ClipTokenizer> ClipTokenizer::Load(const std::string& merges_path, int max_merges) {
  absl::StatusOr<std::string> text = ReadMaybeGzip(merges_path);
  if (!text.ok()) return text.status();
  std::vector<absl::string_view> lines = absl::StrSplit(*text, '\n');
  std::vector<std::pair<std::string, std::string>> merges;
  // Line 0 is a version header; CLIP keeps lines 1 .. max_merges.
  for (size_t line = 1; line < lines.size() && static_cast<int>(merges.size()) < max_merges;
       ++line) {
    absl::string_view l = lines[line];
    if (!l.empty() && l.back() == '\r') l.remove_suffix(1);
    if (l.empty()) continue;
    std::vector<std::string> parts = absl::StrSplit(l, ' ', absl::SkipEmpty());
    if (parts.size() != 2) {
      return absl::DataLossError(absl::StrCat(merges_path, " line ", line + 1,
                                              ": a merge is two symbols separated by a space"));
    }
    merges.emplace_back(std::move(parts[0]), std::move(parts[1]));
  }
  return FromMerges(merges);
}

std::string ClipTokenizer::Clean(std::string_view text) {
  const std::string unescaped = Unescape(Unescape(text));
  const std::vector<UChar32> cps = Decode(unescaped);
  std::string out;
  bool pending_space = false;
  for (UChar32 c : cps) {
    if (IsSpace(c)) {
      pending_space = !out.empty();
      continue;
    }
    if (pending_space) out.push_back(' ');
    pending_space = false;
    Append(u_tolower(c), &out);
  }
  return out;
}

std::vector<std::string> ClipTokenizer::Bpe(const std::string& token) const {
  if (token == kStartText || token == kEndText) return {token};
  std::vector<std::string> word = ByteSymbols(token);
  if (word.empty()) return {};
  word.back() += kEndOfWord;
  while (word.size() > 1) {
    int best = INT_MAX;
    size_t best_at = 0;
    for (size_t i = 0; i + 1 < word.size(); ++i) {
      auto it = ranks_.find(absl::StrCat(word[i], " ", word[i + 1]));
      if (it != ranks_.end() && it->second < best) {
        best = it->second;
        best_at = i;
      }
    }
    if (best == INT_MAX) break;
    const std::string first = word[best_at], second = word[best_at + 1];
    std::vector<std::string> merged;
    for (size_t i = 0; i < word.size();) {
      if (i + 1 < word.size() && word[i] == first && word[i + 1] == second) {
        merged.push_back(first + second);
        i += 2;
      } else {
        merged.push_back(word[i]);
        ++i;
      }
    }
    word = std::move(merged);
  }
  return word;
}

std::vector<int> ClipTokenizer::Encode(std::string_view text) const {
  std::vector<int> ids;
  for (const std::string& piece : PreTokens(Clean(text))) {
    for (const std::string& symbol : Bpe(piece)) {
      auto it = encoder_.find(symbol);
      // Every byte symbol and its end-of-word form is in the vocabulary, so
      // a symbol is missing only if merges produced it without listing it.
      if (it != encoder_.end()) ids.push_back(it->second);
    }
  }
  return ids;
}

ClipTokenizer::Tokens ClipTokenizer::Tokenize(std::string_view text, int context) const {
  Tokens out;
  context = std::max(context, 2);
  std::vector<int> ids = Encode(text);
  out.ids.assign(static_cast<size_t>(context), 0);
  out.ids[0] = start_;
  const size_t room = static_cast<size_t>(context) - 2;
  out.truncated = ids.size() > room;
  const size_t n = std::min(ids.size(), room);
  for (size_t i = 0; i < n; ++i) out.ids[i + 1] = ids[i];
  out.end_index = static_cast<int>(n) + 1;
  out.ids[static_cast<size_t>(out.end_index)] = end_;
  return out;
}

}  // namespace reds
