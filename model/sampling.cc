// Training-sample helpers (see internal/sampling.h).
#include "model/internal/sampling.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <unordered_map>

#include "model/reward_metrics.h"

namespace reds {

SubtaskClasses BuildSubtaskClasses(const std::vector<std::vector<std::string>>& task_instructions) {
  SubtaskClasses out;
  std::unordered_map<std::string, int> index;
  for (const auto& instructions : task_instructions) {
    std::vector<int> classes;
    for (const std::string& text : instructions) {
      auto it = index.find(text);
      if (it == index.end()) {
        it = index.emplace(text, static_cast<int>(out.instructions.size())).first;
        out.instructions.push_back(text);
      }
      classes.push_back(it->second);
    }
    out.classes.push_back(std::move(classes));
  }
  return out;
}

int ProgressivePartnerStep(const EpisodeInfo& info, int step, int offset) {
  const int later = std::min(step + std::max(1, offset), info.num_steps - 1);
  if (later <= step) return -1;
  if (info.labels[static_cast<size_t>(later)] < 0 || info.failed_at(later)) return -1;
  return later;
}

std::vector<int> ValidationSplit(const std::vector<EpisodeSource>& sources, double fraction,
                                 uint64_t seed) {
  std::vector<int> out;
  const int n = static_cast<int>(sources.size());
  if (fraction <= 0 || n < 2) return out;
  std::vector<int> expert, other;
  for (int i = 0; i < n; ++i) (sources[static_cast<size_t>(i)] == EpisodeSource::kExpert ? expert : other).push_back(i);
  std::mt19937_64 rng(seed ^ 0x5eedULL);
  for (std::vector<int>* group : {&expert, &other}) {
    std::shuffle(group->begin(), group->end(), rng);
    if (group->size() < 2) continue;
    int take = std::max(1, static_cast<int>(std::lround(fraction * static_cast<double>(group->size()))));
    take = std::min(take, static_cast<int>(group->size()) - 1);
    out.insert(out.end(), group->begin(), group->begin() + take);
  }
  std::sort(out.begin(), out.end());
  return out;
}

AnchorSampler::AnchorSampler(const std::vector<int64_t>& group_of, bool by_group)
    : by_group_(by_group), num_windows_(group_of.size()) {
  if (!by_group_) return;
  std::map<int64_t, size_t> index;  // ordered: the groups' order is the keys'
  for (int64_t g : group_of) index.emplace(g, 0);
  size_t next = 0;
  for (auto& [key, slot] : index) slot = next++;
  groups_.resize(index.size());
  for (size_t w = 0; w < group_of.size(); ++w) groups_[index[group_of[w]]].push_back(w);
}

size_t AnchorSampler::Draw(std::mt19937_64& rng) const {
  if (!by_group_) return std::uniform_int_distribution<size_t>(0, num_windows_ - 1)(rng);
  const std::vector<size_t>& group =
      groups_[std::uniform_int_distribution<size_t>(0, groups_.size() - 1)(rng)];
  return group[std::uniform_int_distribution<size_t>(0, group.size() - 1)(rng)];
}

float TrainingTargetReward(const EpisodeInfo& info, int step, bool failure_minus_one) {
  return static_cast<float>(GroundTruthReward(info.labels[static_cast<size_t>(step)],
                                              failure_minus_one && info.failed_at(step)));
}

}  // namespace reds
