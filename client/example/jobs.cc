// list_jobs SERVER: the lifecycle through the proto-level API (client/lifecycle_client.h).
#include <cstdio>

#include "client/lifecycle_client.h"

int main(int argc, char** argv) {
  if (argc != 2) return std::fprintf(stderr, "usage: list_jobs HOST:PORT\n"), 2;
  reds::ClientOptions options;
  auto lifecycle = reds::LifecycleClient::Create(reds::MakeChannel(argv[1], options), options);
  auto jobs = lifecycle->ListJobs();
  if (!jobs.ok()) return std::fprintf(stderr, "%s\n", jobs.status().ToString().c_str()), 1;
  std::printf("%d jobs\n", jobs->jobs_size());
  for (const auto& job : jobs->jobs()) std::printf("%s\n", job.id().c_str());
  return 0;
}
