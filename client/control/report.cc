// Episode records and summary tables of the control campaigns.
#include "client/control/report.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <tuple>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "model/file_util.h"

namespace reds::control {
namespace {

double Median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 == 1 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

}  // namespace

std::pair<double, double> WilsonInterval(int successes, int trials, double z) {
  if (trials <= 0) return {0.0, 1.0};
  const double n = trials;
  const double p = successes / n;
  const double z2 = z * z;
  const double centre = (p + z2 / (2 * n)) / (1 + z2 / n);
  const double half = z / (1 + z2 / n) * std::sqrt(p * (1 - p) / n + z2 / (4 * n * n));
  return {std::max(0.0, centre - half), std::min(1.0, centre + half)};
}

EpisodeRecord ToRecord(const EpisodeResult& result, const std::string& agent,
                       const std::string& split, int num_subtasks, const std::string& settings) {
  EpisodeRecord r;
  r.task = result.task;
  r.source = result.source;
  r.agent = agent;
  r.split = split;
  r.seed = result.seed;
  r.success = result.success;
  r.subtasks_reached = result.subtasks_reached;
  r.num_subtasks = num_subtasks;
  r.episode_return = result.episode_return;
  r.dense_return = result.dense_return;
  r.plan_s_per_step = result.plan_s_per_step;
  r.windows_per_s = result.windows_per_s;
  r.wall_s = result.wall_s;
  r.windows = result.windows;
  r.frames = static_cast<int>(result.steps.size());
  for (const PlannedStep& s : result.steps) {
    if (s.inferred_subtask < 0) continue;
    ++r.inferred_frames;
    r.later_frames += s.inferred_subtask > s.true_subtask;
  }
  r.settings = settings;
  return r;
}

absl::Status WriteRecord(const EpisodeRecord& r, const std::string& path) {
  nlohmann::json j = {
      {"task", r.task}, {"source", r.source}, {"agent", r.agent}, {"split", r.split},
      {"seed", r.seed}, {"success", r.success}, {"subtasks_reached", r.subtasks_reached},
      {"num_subtasks", r.num_subtasks}, {"return", r.episode_return},
      {"dense_return", r.dense_return}, {"plan_s_per_step", r.plan_s_per_step},
      {"windows_per_s", r.windows_per_s}, {"wall_s", r.wall_s}, {"windows", r.windows},
      {"frames", r.frames}, {"later_frames", r.later_frames},
      {"inferred_frames", r.inferred_frames}, {"settings", r.settings}};
  std::error_code ec;
  std::filesystem::create_directories(std::filesystem::path(path).parent_path(), ec);
  return WriteFileAtomic(path, j.dump(1) + "\n");
}

absl::StatusOr<EpisodeRecord> ReadRecord(const std::string& path) {
  absl::StatusOr<std::string> text = ReadFile(path);
  if (!text.ok()) return text.status();
  try {
    const nlohmann::json j = nlohmann::json::parse(*text);
    EpisodeRecord r;
    r.task = j.at("task");
    r.source = j.at("source");
    r.agent = j.at("agent");
    r.split = j.at("split");
    r.seed = j.at("seed");
    r.success = j.at("success");
    r.subtasks_reached = j.at("subtasks_reached");
    r.num_subtasks = j.at("num_subtasks");
    r.episode_return = j.at("return");
    r.dense_return = j.at("dense_return");
    r.plan_s_per_step = j.at("plan_s_per_step");
    r.windows_per_s = j.at("windows_per_s");
    r.wall_s = j.at("wall_s");
    r.windows = j.at("windows");
    r.frames = j.at("frames");
    r.later_frames = j.at("later_frames");
    r.inferred_frames = j.at("inferred_frames");
    r.settings = j.at("settings");
    return r;
  } catch (const nlohmann::json::exception& e) {
    return absl::DataLossError(absl::StrCat(path, ": not an episode record: ", e.what()));
  }
}

absl::StatusOr<std::vector<EpisodeRecord>> ReadRecords(const std::string& dir) {
  std::vector<std::string> paths;
  std::error_code ec;
  for (auto it = std::filesystem::recursive_directory_iterator(dir, ec);
       !ec && it != std::filesystem::recursive_directory_iterator(); it.increment(ec)) {
    if (it->is_regular_file() && it->path().extension() == ".json") paths.push_back(it->path());
  }
  if (ec) return absl::NotFoundError(absl::StrCat("cannot list ", dir, ": ", ec.message()));
  std::sort(paths.begin(), paths.end());
  std::vector<EpisodeRecord> out;
  for (const std::string& p : paths) {
    absl::StatusOr<EpisodeRecord> r = ReadRecord(p);
    if (!r.ok()) return r.status();
    out.push_back(*std::move(r));
  }
  return out;
}

std::vector<CellSummary> Summarise(const std::vector<EpisodeRecord>& records) {
  using Key = std::tuple<std::string, std::string, std::string, std::string>;
  std::map<Key, std::vector<const EpisodeRecord*>> cells;
  std::map<std::pair<std::string, std::string>, std::vector<double>> expert_returns;
  for (const EpisodeRecord& r : records) {
    if (r.agent == "expert") {
      expert_returns[{r.task, r.source}].push_back(r.episode_return);
    }
    cells[{r.task, r.source, r.agent, r.split}].push_back(&r);
  }
  std::vector<CellSummary> out;
  for (const auto& [key, list] : cells) {
    CellSummary c;
    std::tie(c.task, c.source, c.agent, c.split) = key;
    c.episodes = static_cast<int>(list.size());
    int later = 0, inferred = 0;
    auto experts = expert_returns.find({c.task, c.source});
    c.median_expert_return =
        experts == expert_returns.end() ? std::nan("") : Median(experts->second);
    for (const EpisodeRecord* r : list) {
      c.successes += r->success;
      c.mean_subtasks += r->subtasks_reached;
      c.mean_return += r->episode_return;
      c.mean_dense_return += r->dense_return;
      c.plan_ms_per_step += 1000.0 * r->plan_s_per_step;
      c.windows_per_s += r->windows_per_s;
      later += r->later_frames;
      inferred += r->inferred_frames;
      if (!r->success) {
        ++c.failed;
        if (c.worst_seed < 0 || r->episode_return > c.worst_ratio) {
          c.worst_seed = static_cast<int64_t>(r->seed);
          c.worst_ratio = r->episode_return;  // divided by the median below
        }
        if (std::isfinite(c.median_expert_return) && r->episode_return > c.median_expert_return) {
          ++c.exploited;
        }
      }
    }
    const double n = std::max(1, c.episodes);
    c.mean_subtasks /= n;
    c.mean_return /= n;
    c.mean_dense_return /= n;
    c.plan_ms_per_step /= n;
    c.windows_per_s /= n;
    c.worst_ratio = c.worst_seed >= 0 && std::isfinite(c.median_expert_return) &&
                            c.median_expert_return != 0
                        ? c.worst_ratio / c.median_expert_return
                        : std::nan("");
    c.later_share = inferred > 0 ? static_cast<double>(later) / inferred : std::nan("");
    std::tie(c.success_lo, c.success_hi) = WilsonInterval(c.successes, c.episodes);
    out.push_back(c);
  }
  return out;
}

std::string SummaryMarkdown(const std::vector<CellSummary>& cells) {
  const auto pct = [](double x) {
    return std::isfinite(x) ? absl::StrFormat("%.0f %%", 100 * x) : std::string("-");
  };
  const auto num = [](double x, int decimals) {
    return std::isfinite(x) ? absl::StrFormat("%.*f", decimals, x) : std::string("-");
  };
  std::ostringstream md;
  md << "| task | split | agent | reward | episodes | success | 95 % interval | subtasks reached | "
        "return | median expert return | exploited / failed | later-subtask frames | "
        "worst failed episode (seed: return / median expert) | plan ms / step | windows / s |\n"
     << "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  for (const CellSummary& c : cells) {
    if (c.agent == "expert") continue;
    md << "| " << c.task << " | " << c.split << " | " << c.agent << " | " << c.source << " | "
       << c.episodes << " | " << c.successes << "/" << c.episodes << " (" << pct(double(c.successes) / std::max(1, c.episodes)) << ") | "
       << pct(c.success_lo) << "-" << pct(c.success_hi) << " | " << num(c.mean_subtasks, 2)
       << " | " << num(c.mean_return, 2) << " | " << num(c.median_expert_return, 2)
       << " | " << (c.exploit_known() ? absl::StrCat(c.exploited) : std::string("-")) << "/"
       << c.failed << " | " << pct(c.later_share) << " | "
       << (c.worst_seed < 0 ? std::string("-")
                            : absl::StrCat(c.worst_seed, ": ", num(c.worst_ratio, 2)))
       << " | " << num(c.plan_ms_per_step, 0) << " | "
       << (c.windows_per_s > 0 ? num(c.windows_per_s, 0) : std::string("-"))
       << " |\n";
  }
  // Pooled over tasks, per split, agent and source.
  std::map<std::tuple<std::string, std::string, std::string>, std::pair<int, int>> pooled;
  std::map<std::tuple<std::string, std::string, std::string>, std::pair<int, int>> exploited;
  // Failed episodes of cells without expert episodes: not in the pooled count.
  std::map<std::tuple<std::string, std::string, std::string>, int> unknown;
  for (const CellSummary& c : cells) {
    if (c.agent == "expert") continue;
    auto& p = pooled[{c.split, c.agent, c.source}];
    p.first += c.successes;
    p.second += c.episodes;
    auto& e = exploited[{c.split, c.agent, c.source}];
    if (c.exploit_known()) {
      e.first += c.exploited;
      e.second += c.failed;
    } else {
      unknown[{c.split, c.agent, c.source}] += c.failed;
    }
  }
  md << "\n| split | agent | reward | tasks pooled: success | 95 % interval | exploited / failed |\n"
     << "|---|---|---|---|---|---|\n";
  for (const auto& [key, p] : pooled) {
    const auto [lo, hi] = WilsonInterval(p.first, p.second);
    const auto& e = exploited[key];
    const int u = unknown[key];
    std::string exploit = e.second > 0 || u == 0 ? absl::StrCat(e.first, "/", e.second)
                                                 : absl::StrCat("-/", u);
    if (e.second > 0 && u > 0) {
      absl::StrAppend(&exploit, " (and ", u, " failed without expert episodes)");
    }
    md << "| " << std::get<0>(key) << " | " << std::get<1>(key) << " | " << std::get<2>(key)
       << " | " << p.first << "/" << p.second << " (" << pct(double(p.first) / std::max(1, p.second))
       << ") | " << pct(lo) << "-" << pct(hi) << " | " << exploit << " |\n";
  }
  return md.str();
}

}  // namespace reds::control

namespace reds::control {

std::string LearnerSummaryMarkdown(const std::vector<LearnerRun>& runs) {
  std::vector<std::string> tasks;
  for (const LearnerRun& r : runs) {
    if (std::find(tasks.begin(), tasks.end(), r.task) == tasks.end()) tasks.push_back(r.task);
  }
  std::string md;
  for (const std::string& task : tasks) {
    const std::vector<MeanCurve> curves = MeanCurves(runs, task);
    // Columns: a quarter, half, three quarters and all of the steps every
    // reward's curve has reached, each snapped to the last evaluation at or
    // before it.
    int64_t common = -1;
    for (const MeanCurve& c : curves) {
      if (c.env_steps.empty()) continue;
      common = common < 0 ? c.env_steps.back() : std::min(common, c.env_steps.back());
    }
    if (common <= 0) continue;
    auto at = [](const MeanCurve& c, int64_t step) {
      double v = std::numeric_limits<double>::quiet_NaN();
      for (size_t i = 0; i < c.env_steps.size() && c.env_steps[i] <= step; ++i) v = c.success_rate[i];
      return v;
    };
    const std::vector<int64_t> columns = {common / 4, common / 2, 3 * common / 4, common};
    const MeanCurve* dense = nullptr;
    for (const MeanCurve& c : curves) {
      if (c.reward == "dense") dense = &c;
    }
    absl::StrAppend(&md, "### Learner (SAC): ", task, "\n\nEvaluation success rate, mean over "
                    "training seeds, at environment steps:\n\n| reward | seeds |");
    for (int64_t s : columns) absl::StrAppend(&md, " ", s, " |");
    absl::StrAppend(&md, " vs dense at ", common, " |\n|---|---|");
    for (size_t i = 0; i < columns.size(); ++i) absl::StrAppend(&md, "---|");
    absl::StrAppend(&md, "---|\n");
    for (const MeanCurve& c : curves) {
      absl::StrAppend(&md, "| ", c.reward, " | ", c.seeds, " |");
      for (int64_t s : columns) {
        const double v = at(c, s);
        absl::StrAppend(&md, " ", std::isfinite(v) ? absl::StrFormat("%.0f %%", 100 * v) : "-", " |");
      }
      std::string versus = "-";
      if (dense != nullptr && &c != dense) {
        const double d = at(*dense, common);
        if (std::isfinite(d) && d >= 0.5) {
          versus = absl::StrFormat("%.2f", at(c, common) / d);
        } else if (std::isfinite(d)) {
          versus = absl::StrFormat("dense %.0f %% (< 50 %%)", 100 * d);
        }
      }
      absl::StrAppend(&md, " ", versus, " |\n");
    }
    absl::StrAppend(&md, "\n");
  }
  return md;
}

}  // namespace reds::control
