// Episode records of the control campaigns on disk (one JSON file per
// episode, so a campaign resumes where it stopped), and what the summary
// tables compute from them: success with a 95 % Wilson interval, subtasks
// reached, returns, planning cost, and reward exploitation (failed episodes
// whose learned-reward return beats the median expert episode's; frames
// whose inferred subtask is later than the truth).
#ifndef REDS_CLIENT_CONTROL_REPORT_H_
#define REDS_CLIENT_CONTROL_REPORT_H_

#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/control/learner.h"
#include "client/control/planner.h"

namespace reds::control {

// The 95 % Wilson score interval of k successes in n trials, in [0, 1]
// ({0, 1} for n = 0).
std::pair<double, double> WilsonInterval(int successes, int trials, double z = 1.96);

// What is kept of an episode: everything but its frames.
struct EpisodeRecord {
  std::string task, source, agent;  // agent: "planner", "expert", "sac", ...
  std::string split;                // "validation", "test", ...
  uint64_t seed = 0;
  bool success = false;
  int subtasks_reached = 0;
  int num_subtasks = 0;
  double episode_return = 0, dense_return = 0;
  double plan_s_per_step = 0, windows_per_s = 0, wall_s = 0;
  int64_t windows = 0;
  int frames = 0;             // steps + 1
  int later_frames = 0;       // inferred subtask later than the honest truth
  int inferred_frames = 0;    // frames with an inferred subtask (served sources)
  std::string settings;       // the agent's settings, as text (resume checks them)
};
EpisodeRecord ToRecord(const EpisodeResult& result, const std::string& agent,
                       const std::string& split, int num_subtasks, const std::string& settings);

// Atomic write (temporary file + rename); INTERNAL on I/O failure.
absl::Status WriteRecord(const EpisodeRecord& record, const std::string& path);
// NOT_FOUND for a missing file, DATA_LOSS for a malformed one.
absl::StatusOr<EpisodeRecord> ReadRecord(const std::string& path);
// Every *.json record under `dir` (recursively), sorted by path.
absl::StatusOr<std::vector<EpisodeRecord>> ReadRecords(const std::string& dir);

// One cell of a summary table: the episodes of one task, source and agent.
struct CellSummary {
  std::string task, source, agent, split;
  int episodes = 0, successes = 0;
  double success_lo = 0, success_hi = 0;  // Wilson 95 %
  double mean_subtasks = 0;
  double mean_return = 0, mean_dense_return = 0;
  double plan_ms_per_step = 0, windows_per_s = 0;
  // Exploitation: against the median return of the expert episodes of the
  // same task and source (NaN fields without any).
  double median_expert_return = 0;
  // Failed episodes, and those with return > median expert (not counted,
  // and shown as "-", without expert episodes to compare with).
  int failed = 0, exploited = 0;
  bool exploit_known() const { return std::isfinite(median_expert_return); }
  double later_share = 0;         // frames with a later inferred subtask / frames inferred
  // The worst case: the failed episode with the highest return (its seed;
  // -1 without failed episodes) and that return over the median expert's.
  int64_t worst_seed = -1;
  double worst_ratio = 0;
};
std::vector<CellSummary> Summarise(const std::vector<EpisodeRecord>& records);
// The cells as a markdown table, and the pooled success of each
// (source, agent) over tasks.
std::string SummaryMarkdown(const std::vector<CellSummary>& cells);

// The learner runs as one table per task: the mean success rate over
// training seeds at a quarter, half, three quarters and all of the steps
// every reward reached, and each reward's final success over the dense
// reward's (where the dense learner reaches >= 50 %, the condition).
std::string LearnerSummaryMarkdown(const std::vector<LearnerRun>& runs);

}  // namespace reds::control

#endif  // REDS_CLIENT_CONTROL_REPORT_H_
