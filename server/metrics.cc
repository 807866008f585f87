#include "server/metrics.h"

#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace reds {
namespace {

void AtomicAdd(std::atomic<double>* a, double v) {
  double old = a->load(std::memory_order_relaxed);
  while (!a->compare_exchange_weak(old, old + v, std::memory_order_relaxed)) {
  }
}

std::string FormatValue(double v) {
  if (std::isinf(v)) return v > 0 ? "+Inf" : "-Inf";
  if (std::isnan(v)) return "NaN";
  if (v == std::floor(v) && std::fabs(v) < 1e15) return absl::StrFormat("%.0f", v);
  return absl::StrFormat("%.9g", v);
}

std::string LabelString(const std::vector<std::string>& names, const LabelValues& values,
                        const std::string& extra_name = "", const std::string& extra_value = "") {
  std::string out;
  for (size_t i = 0; i < names.size() && i < values.size(); ++i) {
    absl::StrAppend(&out, out.empty() ? "" : ",", names[i], "=\"", EscapeLabelValue(values[i]),
                    "\"");
  }
  if (!extra_name.empty()) {
    absl::StrAppend(&out, out.empty() ? "" : ",", extra_name, "=\"", extra_value, "\"");
  }
  return out.empty() ? "" : absl::StrCat("{", out, "}");
}

std::string EscapeHelp(const std::string& help) {
  std::string out;
  for (char c : help) {
    if (c == '\\') out += "\\\\";
    else if (c == '\n') out += "\\n";
    else out.push_back(c);
  }
  return out;
}

}  // namespace

std::string EscapeLabelValue(const std::string& value) {
  std::string out;
  for (char c : value) {
    if (c == '\\') out += "\\\\";
    else if (c == '"') out += "\\\"";
    else if (c == '\n') out += "\\n";
    else out.push_back(c);
  }
  return out;
}

void Counter::Increment(double v) { AtomicAdd(&value_, v); }
void Gauge::Add(double v) { AtomicAdd(&value_, v); }

Histogram::Histogram(std::vector<double> bounds)
    : bounds_(std::move(bounds)), buckets_(new std::atomic<uint64_t>[bounds_.size() + 1]) {
  for (size_t i = 0; i <= bounds_.size(); ++i) buckets_[i].store(0);
}

void Histogram::Observe(double v) {
  size_t i = 0;
  while (i < bounds_.size() && v > bounds_[i]) ++i;
  buckets_[i].fetch_add(1, std::memory_order_relaxed);
  AtomicAdd(&sum_, v);
  count_.fetch_add(1, std::memory_order_relaxed);
}

std::vector<uint64_t> Histogram::CumulativeCounts() const {
  std::vector<uint64_t> out(bounds_.size() + 1);
  uint64_t total = 0;
  for (size_t i = 0; i <= bounds_.size(); ++i) {
    total += buckets_[i].load(std::memory_order_relaxed);
    out[i] = total;
  }
  return out;
}

template <typename T>
T* MetricsRegistry::Family<T>::Get(const LabelValues& values) {
  absl::MutexLock lock(&mu_);
  auto it = children_.find(values);
  if (it != children_.end()) return it->second.get();
  std::unique_ptr<T> child;
  if constexpr (std::is_same_v<T, Histogram>) {
    child = std::make_unique<Histogram>(bounds_);
  } else {
    child = std::make_unique<T>();
  }
  T* raw = child.get();
  children_.emplace(values, std::move(child));
  return raw;
}

template class MetricsRegistry::Family<Counter>;
template class MetricsRegistry::Family<Gauge>;
template class MetricsRegistry::Family<Histogram>;

MetricsRegistry::Family<Counter>* MetricsRegistry::AddCounter(const std::string& name,
                                                              const std::string& help,
                                                              std::vector<std::string> labels) {
  auto family = std::make_unique<Family<Counter>>();
  family->name_ = name;
  family->help_ = help;
  family->labels_ = std::move(labels);
  absl::MutexLock lock(&mu_);
  counters_.push_back(std::move(family));
  return counters_.back().get();
}

MetricsRegistry::Family<Gauge>* MetricsRegistry::AddGauge(const std::string& name,
                                                          const std::string& help,
                                                          std::vector<std::string> labels) {
  auto family = std::make_unique<Family<Gauge>>();
  family->name_ = name;
  family->help_ = help;
  family->labels_ = std::move(labels);
  absl::MutexLock lock(&mu_);
  gauges_.push_back(std::move(family));
  return gauges_.back().get();
}

MetricsRegistry::Family<Histogram>* MetricsRegistry::AddHistogram(
    const std::string& name, const std::string& help, std::vector<std::string> labels,
    std::vector<double> bounds) {
  auto family = std::make_unique<Family<Histogram>>();
  family->name_ = name;
  family->help_ = help;
  family->labels_ = std::move(labels);
  family->bounds_ = std::move(bounds);
  absl::MutexLock lock(&mu_);
  histograms_.push_back(std::move(family));
  return histograms_.back().get();
}

void MetricsRegistry::AddCollector(std::function<void()> collector) {
  absl::MutexLock lock(&mu_);
  collectors_.push_back(std::move(collector));
}

std::vector<double> MetricsRegistry::ExponentialBounds(double start, double factor, int count) {
  std::vector<double> out;
  double v = start;
  for (int i = 0; i < count; ++i, v *= factor) out.push_back(v);
  return out;
}

std::string MetricsRegistry::Render() const {
  std::vector<std::function<void()>> collectors;
  {
    absl::MutexLock lock(&mu_);
    collectors = collectors_;
  }
  for (auto& c : collectors) c();
  std::string out;
  absl::MutexLock lock(&mu_);
  for (const auto& f : counters_) {
    absl::StrAppend(&out, "# HELP ", f->name_, " ", EscapeHelp(f->help_), "\n# TYPE ", f->name_,
                    " counter\n");
    absl::MutexLock flock(&f->mu_);
    for (const auto& [values, c] : f->children_) {
      absl::StrAppend(&out, f->name_, LabelString(f->labels_, values), " ", FormatValue(c->value()),
                      "\n");
    }
  }
  for (const auto& f : gauges_) {
    absl::StrAppend(&out, "# HELP ", f->name_, " ", EscapeHelp(f->help_), "\n# TYPE ", f->name_,
                    " gauge\n");
    absl::MutexLock flock(&f->mu_);
    for (const auto& [values, g] : f->children_) {
      absl::StrAppend(&out, f->name_, LabelString(f->labels_, values), " ", FormatValue(g->value()),
                      "\n");
    }
  }
  for (const auto& f : histograms_) {
    absl::StrAppend(&out, "# HELP ", f->name_, " ", EscapeHelp(f->help_), "\n# TYPE ", f->name_,
                    " histogram\n");
    absl::MutexLock flock(&f->mu_);
    for (const auto& [values, h] : f->children_) {
      const std::vector<uint64_t> counts = h->CumulativeCounts();
      for (size_t i = 0; i < counts.size(); ++i) {
        const double bound =
            i < h->bounds().size() ? h->bounds()[i] : std::numeric_limits<double>::infinity();
        absl::StrAppend(&out, f->name_, "_bucket",
                        LabelString(f->labels_, values, "le", FormatValue(bound)), " ", counts[i],
                        "\n");
      }
      absl::StrAppend(&out, f->name_, "_sum", LabelString(f->labels_, values), " ",
                      FormatValue(h->sum()), "\n");
      absl::StrAppend(&out, f->name_, "_count", LabelString(f->labels_, values), " ", h->count(),
                      "\n");
    }
  }
  return out;
}

}  // namespace reds
