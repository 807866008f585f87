// reds-sim: the MuJoCo task suite's command line.
//   reds-sim tasks
//   reds-sim generate --task T --episodes N --policy expert|suboptimal|unseen --seed S --out DIR
//                     [--size 64] [--cameras front,wrist] [--variants ...]
//   reds-sim render --task T --seed S [--policy expert] --video OUT.mp4 --sheet OUT.png
//   reds-sim eval --task T|all --episodes N --policy P   (success rates, no rendering)
//   reds-sim scene --task T --out FILE.xml               (the built-in MJCF scene)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <unistd.h>
#include <fstream>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include <glog/logging.h>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "model/dataset.h"
#include "model/status_macros.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"
#include "opencv2/videoio.hpp"
#include "sim/sim.h"

ABSL_FLAG(std::string, task, "", "task name (see `reds-sim tasks`); `eval` also takes 'all'");
ABSL_FLAG(int, episodes, 10, "number of episodes (seeds seed, seed+1, ...)");
ABSL_FLAG(std::string, policy, "expert",
          "expert | suboptimal (failures of the kinds training data uses) | unseen (failures no "
          "training data uses: slip, drop, overshoot, late_stall; for testing only)");
ABSL_FLAG(uint64_t, seed, 0, "first seed");
ABSL_FLAG(std::string, out, "", "generate: dataset folder (appended to); scene: output file");
ABSL_FLAG(int, size, 0, "frame size in pixels (0: 64 for generate, 224 for render)");
ABSL_FLAG(std::string, cameras, "front,wrist", "comma-separated cameras: front, wrist");
ABSL_FLAG(std::string, variants, "",
          "comma-separated visual variants: lighting, table, camera, distractors, or all");
ABSL_FLAG(int, max_steps, 150, "environment steps per episode");
ABSL_FLAG(bool, shadows, true, "render shadows");
ABSL_FLAG(std::string, render_detail, "reference",
          "tessellation: reference (the frames the measured models saw) or fast (about half "
          "the render time; docs/SIM.md, \"Render detail\")");
ABSL_FLAG(std::string, scene_file, "", "MJCF file replacing the task's built-in scene");
ABSL_FLAG(std::string, video, "", "render: output video (.mp4, mp4v codec)");
ABSL_FLAG(std::string, sheet, "", "render: output contact sheet (.png)");
ABSL_FLAG(int, sheet_frames, 16, "render: frames on the contact sheet");
ABSL_FLAG(bool, trace, false, "eval: print state, action, labels and dense reward of every step");

namespace reds {
namespace {

constexpr char kUsage[] = R"(reds-sim: MuJoCo tasks, scripted experts and datasets for REDS.

Commands:
  reds-sim tasks
      Lists the tasks with their subtasks, predicates and instructions.
  reds-sim generate --task T --episodes N --policy expert|suboptimal|unseen --seed S --out DIR
                    [--size 64] [--cameras front,wrist] [--variants ...] [--max_steps 150]
      Writes a segmented dataset (model/dataset.h format) for `reds train --data DIR`.
      Policies: expert (scripted, succeeds); suboptimal (the expert perturbed in the
      ways training data uses: noise, stop, stop_retreat, back, wrong_target,
      random); unseen (the expert perturbed in ways no training data uses, for
      test sets only: slip - loses its hold part way and goes on as if holding;
      drop - lets go of a lifted object or of the handle mid-way; overshoot -
      drives the object past its goal, back and forth where it can; late_stall -
      stops just short of the last predicate). docs/SIM.md, "Policies".
  reds-sim render --task T --seed S [--policy expert] --video OUT.mp4 --sheet OUT.png
                  [--size 224] [--cameras front,wrist]
      Writes a video and a contact sheet, each frame labelled with its step and subtask.
  reds-sim eval --task T|all --episodes N --policy expert|suboptimal|unseen [--seed S]
      Success rate and reached subtasks without rendering.
  reds-sim scene --task T --out FILE.xml
      Writes the task's built-in MJCF scene (edit it and pass --scene_file).
)";

absl::StatusOr<SimOptions> OptionsFromFlags(int default_size) {
  SimOptions options;
  options.cameras.clear();
  for (absl::string_view c : absl::StrSplit(absl::GetFlag(FLAGS_cameras), ',', absl::SkipEmpty())) {
    options.cameras.emplace_back(c);
  }
  const int size = absl::GetFlag(FLAGS_size);
  options.image_size = size == 0 ? default_size : size;
  options.max_steps = absl::GetFlag(FLAGS_max_steps);
  options.shadows = absl::GetFlag(FLAGS_shadows);
  ASSIGN_OR_RETURN(options.render_detail, ParseSimRenderDetail(absl::GetFlag(FLAGS_render_detail)));
  options.scene_file = absl::GetFlag(FLAGS_scene_file);
  for (absl::string_view v : absl::StrSplit(absl::GetFlag(FLAGS_variants), ',', absl::SkipEmpty())) {
    if (v == "lighting" || v == "all") options.variants.lighting = true;
    if (v == "table" || v == "all") options.variants.table_colour = true;
    if (v == "camera" || v == "all") options.variants.camera_pose = true;
    if (v == "distractors" || v == "all") options.variants.distractors = true;
    if (v != "lighting" && v != "table" && v != "camera" && v != "distractors" && v != "all") {
      return absl::InvalidArgumentError(absl::StrCat("unknown variant '", v, "'"));
    }
  }
  RETURN_IF_ERROR(ValidateSimOptions(options));
  return options;
}

std::string FormatDuration(double seconds) {
  int s = static_cast<int>(seconds + 0.5);
  return absl::StrFormat("%d:%02d", s / 60, s % 60);
}

absl::Status Tasks() {
  for (const SimTaskInfo& task : ListSimTasks()) {
    std::cout << task.name << " (object: " << task.object << ") - " << task.description << "\n";
    for (int i = 0; i < task.num_subtasks(); ++i) {
      std::cout << "  " << i << ". " << task.instructions[i] << "\n"
                << "     done when: " << task.predicates[i] << "\n";
    }
  }
  return absl::OkStatus();
}

absl::Status Generate() {
  const std::string task = absl::GetFlag(FLAGS_task);
  const std::string out = absl::GetFlag(FLAGS_out);
  const int episodes = absl::GetFlag(FLAGS_episodes);
  if (out.empty()) return absl::InvalidArgumentError("--out is required");
  if (episodes < 1) return absl::InvalidArgumentError("--episodes must be >= 1");
  ASSIGN_OR_RETURN(SimPolicyKind kind, ParseSimPolicyKind(absl::GetFlag(FLAGS_policy)));
  ASSIGN_OR_RETURN(SimOptions options, OptionsFromFlags(64));
  if (options.cameras.empty()) return absl::InvalidArgumentError("--cameras must name a camera");
  ASSIGN_OR_RETURN(auto env, SimEnvironment::Create(task, options));
  ASSIGN_OR_RETURN(auto writer, DatasetWriter::Create(out));
  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  const auto start = std::chrono::steady_clock::now();
  int successes = 0;
  std::map<int, int> final_labels;
  for (int i = 0; i < episodes; ++i) {
    ASSIGN_OR_RETURN(SimEpisode episode, RunSimEpisode(*env, kind, seed + i));
    successes += episode.info.success ? 1 : 0;
    final_labels[episode.info.labels.back()]++;
    ASSIGN_OR_RETURN(std::string id, writer->Add(std::move(episode.info), episode.frames));
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    const double rate = (i + 1) / std::max(elapsed, 1e-9);
    const int width = 30;
    const int filled = (i + 1) * width / episodes;
    // A redrawn bar on a terminal; one line per tenth of the run in a log.
    const bool tty = isatty(STDERR_FILENO) != 0;
    if (!tty && (i + 1) % std::max(1, episodes / 10) != 0 && i + 1 != episodes) continue;
    std::fprintf(stderr, "%s%s %s [%s%s] %d/%d episodes  %.2f ep/s  ETA %s  success %d%%%s",
                 tty ? "\r" : "", task.c_str(), SimPolicyKindName(kind),
                 std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(), i + 1,
                 episodes, rate, FormatDuration((episodes - i - 1) / rate).c_str(),
                 100 * successes / (i + 1), tty ? "   " : "\n");
    std::fflush(stderr);
  }
  if (isatty(STDERR_FILENO)) std::fprintf(stderr, "\n");
  std::vector<std::string> histogram;
  for (const auto& [label, count] : final_labels) histogram.push_back(absl::StrCat(label, ":", count));
  std::cout << absl::StrFormat("wrote %d %s episodes of %s to %s (success %d/%d; final subtask %s)\n",
                               episodes, SimPolicyKindName(kind), task, out, successes, episodes,
                               absl::StrJoin(histogram, " "));
  return absl::OkStatus();
}

absl::Status Eval() {
  const std::string which = absl::GetFlag(FLAGS_task);
  ASSIGN_OR_RETURN(SimPolicyKind kind, ParseSimPolicyKind(absl::GetFlag(FLAGS_policy)));
  std::vector<std::string> names;
  if (which == "all") {
    for (const SimTaskInfo& t : ListSimTasks()) names.push_back(t.name);
  } else {
    names.push_back(which);
  }
  SimOptions options;
  options.cameras.clear();
  options.max_steps = absl::GetFlag(FLAGS_max_steps);
  const int episodes = absl::GetFlag(FLAGS_episodes);
  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  for (const std::string& name : names) {
    ASSIGN_OR_RETURN(auto env, SimEnvironment::Create(name, options));
    int successes = 0;
    double final_dense = 0;  // sum over episodes
    std::map<int, int> max_labels;
    std::map<std::string, std::pair<int, int>> modes;  // mode -> (episodes, successes)
    std::vector<uint64_t> failed;
    for (int i = 0; i < episodes; ++i) {
      ASSIGN_OR_RETURN(SimEpisode episode, RunSimEpisode(*env, kind, seed + i));
      if (absl::GetFlag(FLAGS_trace)) {
        for (int t = 0; t < episode.info.num_steps; ++t) {
          std::string line = absl::StrFormat("%s seed %d t=%3d label %d honest %d dense %.3f "
                                             "state [%s]", name, seed + i, t, episode.info.labels[t],
                                             episode.honest_labels[t], episode.info.dense_reward[t],
                                             absl::StrJoin(episode.states[t], " ", [](std::string* o, double v) {
                                               absl::StrAppend(o, absl::StrFormat("%.3f", v));
                                             }));
          if (t < static_cast<int>(episode.actions.size())) {
            const auto& a = episode.actions[t];
            absl::StrAppend(&line, absl::StrFormat(" action [%.2f %.2f %.2f %.2f]", a[0], a[1], a[2], a[3]));
          }
          std::cout << line << "\n";
        }
      }
      successes += episode.info.success;
      final_dense += episode.info.dense_reward.back();
      max_labels[*std::max_element(episode.info.labels.begin(), episode.info.labels.end())]++;
      modes[episode.mode].first++;
      modes[episode.mode].second += episode.info.success;
      if (!episode.info.success) failed.push_back(seed + i);
    }
    std::vector<std::string> histogram, mode_text, failed_text;
    for (const auto& [label, count] : max_labels) histogram.push_back(absl::StrCat(label, ":", count));
    for (const auto& [mode, c] : modes) mode_text.push_back(absl::StrCat(mode, " ", c.second, "/", c.first));
    for (size_t i = 0; i < std::min<size_t>(failed.size(), 10); ++i) failed_text.push_back(absl::StrCat(failed[i]));
    std::cout << absl::StrFormat("%-13s %s success %2d/%d  max subtask {%s}  final dense reward "
                                 "%.2f  modes {%s}  failed seeds {%s}\n",
                                 name, SimPolicyKindName(kind), successes, episodes,
                                 absl::StrJoin(histogram, " "),
                                 episodes > 0 ? final_dense / episodes : 0.0,
                                 absl::StrJoin(mode_text, ", "),
                                 absl::StrJoin(failed_text, " "));
  }
  return absl::OkStatus();
}

// Draws `text` with a dark outline so it reads on any background.
void PutLabel(cv::Mat& image, const std::string& text, cv::Point origin, double scale) {
  cv::putText(image, text, origin, cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(0, 0, 0), 3,
              cv::LINE_AA);
  cv::putText(image, text, origin, cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(255, 255, 255), 1,
              cv::LINE_AA);
}

// The cameras of step t side by side (BGR, each at least 224 px), labelled.
cv::Mat Panel(const SimEpisode& episode, const SimTaskInfo& task, int t) {
  std::vector<cv::Mat> views;
  for (const auto& camera : episode.frames) {
    cv::Mat bgr;
    cv::cvtColor(camera[t], bgr, cv::COLOR_RGB2BGR);
    if (bgr.cols < 224) cv::resize(bgr, bgr, cv::Size(224, 224), 0, 0, cv::INTER_NEAREST);
    views.push_back(bgr);
  }
  cv::Mat row;
  cv::hconcat(views, row);
  cv::Mat panel(row.rows + 40, row.cols, CV_8UC3, cv::Scalar(40, 40, 40));
  row.copyTo(panel(cv::Rect(0, 0, row.cols, row.rows)));
  const int label = episode.info.labels[t];
  static const cv::Scalar kColours[] = {cv::Scalar(60, 60, 220), cv::Scalar(40, 180, 240),
                                        cv::Scalar(60, 200, 60), cv::Scalar(220, 160, 60)};
  cv::rectangle(panel, cv::Rect(0, row.rows, panel.cols, 6), kColours[label % 4], cv::FILLED);
  const std::string text = absl::StrFormat("t=%d subtask %d/%d dense %.2f%s", t, label,
                                           task.num_subtasks() - 1, episode.info.dense_reward[t],
                                           episode.info.failed_at(t) ? " FAILED" : "");
  // Shrunk to fit one camera's width.
  int baseline = 0;
  const int width = cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, 0.6, 1, &baseline).width;
  const double scale = std::min(0.6, 0.6 * (panel.cols - 12) / std::max(width, 1));
  PutLabel(panel, text, cv::Point(6, row.rows + 28), scale);
  return panel;
}

absl::Status Render() {
  const std::string task_name = absl::GetFlag(FLAGS_task);
  const std::string video = absl::GetFlag(FLAGS_video);
  const std::string sheet = absl::GetFlag(FLAGS_sheet);
  if (video.empty() && sheet.empty()) return absl::InvalidArgumentError("give --video and/or --sheet");
  ASSIGN_OR_RETURN(SimPolicyKind kind, ParseSimPolicyKind(absl::GetFlag(FLAGS_policy)));
  ASSIGN_OR_RETURN(SimOptions options, OptionsFromFlags(224));
  if (options.cameras.empty()) return absl::InvalidArgumentError("--cameras must name a camera");
  ASSIGN_OR_RETURN(auto env, SimEnvironment::Create(task_name, options));
  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  ASSIGN_OR_RETURN(SimEpisode episode, RunSimEpisode(*env, kind, seed));
  const SimTaskInfo& task = env->task();
  const int steps = episode.info.num_steps;
  std::cout << absl::StrFormat("%s seed %d %s (%s): %s, final subtask %d\n", task.name, seed,
                               SimPolicyKindName(kind), episode.mode,
                               episode.info.success ? "success" : "failure",
                               episode.info.labels.back());
  if (!video.empty()) {
    cv::Mat first = Panel(episode, task, 0);
    cv::VideoWriter writer;
    try {
      writer.open(video, cv::VideoWriter::fourcc('m', 'p', '4', 'v'), 25, first.size());
    } catch (const cv::Exception& e) {
      return absl::InternalError(absl::StrCat("OpenCV cannot open ", video, ": ", e.what()));
    }
    if (!writer.isOpened()) {
      return absl::InternalError(absl::StrCat("OpenCV cannot write an mp4v video to ", video));
    }
    for (int t = 0; t < steps; ++t) writer.write(Panel(episode, task, t));
    writer.release();
    std::cout << "wrote " << video << " (" << steps << " frames, 25 fps)\n";
  }
  if (!sheet.empty()) {
    const int count = std::clamp(absl::GetFlag(FLAGS_sheet_frames), 1, steps);
    const int columns = std::min(count, episode.frames.size() > 1 ? 4 : 6);
    std::vector<cv::Mat> panels;
    for (int i = 0; i < count; ++i) {
      int t = count == 1 ? 0 : static_cast<int>(std::lround(i * (steps - 1.0) / (count - 1)));
      panels.push_back(Panel(episode, task, t));
    }
    const cv::Size cell = panels[0].size();
    const int rows = (count + columns - 1) / columns;
    const int header = 34 + 24 * task.num_subtasks();
    cv::Mat image(header + rows * (cell.height + 6), columns * (cell.width + 6), CV_8UC3,
                  cv::Scalar(25, 25, 25));
    PutLabel(image, absl::StrFormat("%s  seed %d  %s (%s)  %s", task.name, seed,
                                    SimPolicyKindName(kind), episode.mode,
                                    episode.info.success ? "success" : "failure"),
             cv::Point(8, 24), 0.7);
    for (int i = 0; i < task.num_subtasks(); ++i) {
      PutLabel(image, absl::StrFormat("subtask %d: %s", i, task.instructions[i]),
               cv::Point(8, 50 + 24 * i), 0.55);
    }
    for (int i = 0; i < count; ++i) {
      int r = i / columns, c = i % columns;
      panels[i].copyTo(image(cv::Rect(c * (cell.width + 6), header + r * (cell.height + 6),
                                      cell.width, cell.height)));
    }
    bool written = false;
    try {
      written = cv::imwrite(sheet, image);
    } catch (const cv::Exception& e) {
      return absl::InternalError(absl::StrCat("OpenCV cannot write ", sheet, ": ", e.what()));
    }
    if (!written) return absl::InternalError(absl::StrCat("cannot write ", sheet));
    std::cout << "wrote " << sheet << "\n";
  }
  return absl::OkStatus();
}

absl::Status Scene() {
  const std::string out = absl::GetFlag(FLAGS_out);
  ASSIGN_OR_RETURN(std::string xml, SimSceneXml(absl::GetFlag(FLAGS_task)));
  if (out.empty()) {
    std::cout << xml;
    return absl::OkStatus();
  }
  std::ofstream file(out);
  file << xml;
  file.close();
  if (!file) return absl::InternalError(absl::StrCat("cannot write ", out));
  std::cout << "wrote " << out << "\n";
  return absl::OkStatus();
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(reds::kUsage);
  std::vector<char*> args = absl::ParseCommandLine(argc, argv);
  google::InitGoogleLogging(argv[0]);
  FLAGS_logtostderr = true;
  FLAGS_minloglevel = 1;
  if (args.size() != 2) {
    std::cerr << reds::kUsage << "\nGive exactly one command (see --help).\n";
    return 2;
  }
  const std::string command = args[1];
  absl::Status status;
  if (command == "tasks") {
    status = reds::Tasks();
  } else if (command == "generate") {
    status = reds::Generate();
  } else if (command == "render") {
    status = reds::Render();
  } else if (command == "eval") {
    status = reds::Eval();
  } else if (command == "scene") {
    status = reds::Scene();
  } else {
    std::cerr << "unknown command '" << command << "'\n" << reds::kUsage;
    return 2;
  }
  if (!status.ok()) {
    std::cerr << "reds-sim " << command << ": " << status << "\n";
    return 1;
  }
  return 0;
}
