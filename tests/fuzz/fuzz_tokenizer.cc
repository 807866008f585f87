// Fuzz target: CLIP's byte-pair tokenizer (model/clip_tokenizer.h). The
// first input byte splits the rest into a merges vocabulary (written as the
// plain-text merges file a user supplies) and a text to tokenize with it.
// A bad vocabulary must be a status; any text must tokenize.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "model/clip_tokenizer.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string path =
      std::filesystem::temp_directory_path() / ("reds_fuzz_vocab_" + std::to_string(::getpid()) + ".txt");
  if (size < 1) return 0;
  const size_t split = 1 + (size - 1) * data[0] / 256;
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data) + 1, static_cast<std::streamsize>(split - 1));
  }
  const std::string text(reinterpret_cast<const char*>(data) + split, size - split);
  auto tokenizer = reds::ClipTokenizer::Load(path);
  if (tokenizer.ok()) {
    (void)tokenizer->Encode(text);
    (void)tokenizer->Tokenize(text);
  }
  return 0;
}
