// Transport and access of the server: bearer tokens with scopes on every RPC
// (no token, bad token, wrong scope, right scope), the token file re-read on
// change, health checks open, the refusal to listen on a non-loopback
// address without tokens, and TLS / mutual TLS with certificates the test
// makes with the `openssl` command, rotated on disk without a restart.
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "client/lifecycle_client.h"
#include "client/reward_client.h"
#include "gmock/gmock.h"
#include "grpcpp/impl/codegen/client_unary_call.h"
#include "gtest/gtest.h"
#include "server/auth.h"
#include "server/reward_server.h"
#include "server/tls_files.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {
namespace fs = std::filesystem;

constexpr char kScoreToken[] = "score-token-123";
constexpr char kAdminToken[] = "admin-token-456";

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

// The HealthCheckResponse.status (1 SERVING) or -code, without a token.
int HealthStatus(grpc::Channel* channel) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  grpc::internal::RpcMethod method("/grpc.health.v1.Health/Check", grpc::internal::RpcMethod::NORMAL_RPC);
  grpc::Slice empty("");
  grpc::ByteBuffer request(&empty, 1), response;
  grpc::Status status = grpc::internal::BlockingUnaryCall<grpc::ByteBuffer, grpc::ByteBuffer>(
      channel, method, &context, request, &response);
  if (!status.ok()) return -static_cast<int>(status.error_code());
  std::vector<grpc::Slice> slices;
  (void)response.Dump(&slices);
  std::string bytes;
  for (auto& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  return bytes.size() >= 2 && bytes[0] == 0x08 ? bytes[1] : 0;
}

class SecurityTest : public testing_util::ServerTest {
 protected:
  SecurityTest() : ServerTest("reds_security") {}
  void SetUp() override {
    ServerTest::SetUp();
    testing_util::WriteVersion(models_, "tiny", 1, 1);
    tokens_ = dir_ + "/tokens.txt";
    std::ofstream(tokens_) << "# name scope sha256\n"
                           << "scorer score " << TokenDigest(kScoreToken) << "\n"
                           << "ops admin " << TokenDigest(kAdminToken) << "\n";
  }

  ServerOptions Options() override {
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.data_root = dir_ + "/data";
    return options;
  }

  // Makes a CA, a server certificate for 127.0.0.1 and a client certificate:
  // ca<S>.pem, server<S>.pem / .key, client<S>.pem / .key for suffix S ("2":
  // a second CA and what it signed, what a rotation moves to).
  void MakeCertificates(const std::string& s = "") {
    const std::string key = "-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
    const std::string ca = absl::StrCat("-CA ca", s, ".pem -CAkey ca", s, ".key -CAcreateserial");
    const std::string script = absl::StrCat(
        "cd ", dir_, " && ( set -e; ",
        "openssl req -x509 ", key, " -keyout ca", s, ".key -out ca", s, ".pem -days 2 -subj /CN=reds-test-ca", s, " && ",
        "openssl req ", key, " -keyout server", s, ".key -out server", s, ".csr -subj /CN=localhost && ",
        "printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\\n' > san", s, ".ext && ",
        "openssl x509 -req -in server", s, ".csr ", ca, " -out server", s, ".pem -days 2 -extfile san", s, ".ext && ",
        "openssl req ", key, " -keyout client", s, ".key -out client", s, ".csr -subj /CN=robot && ",
        "openssl x509 -req -in client", s, ".csr ", ca, " -out client", s, ".pem -days 2",
        " ) > openssl", s, ".log 2>&1");
    ASSERT_EQ(std::system(script.c_str()), 0) << ReadAll(absl::StrCat(dir_, "/openssl", s, ".log"));
  }

  // Writes `contents` to `path` as an operator's tool would: a temporary
  // file renamed into place.
  static void Replace(const std::string& path, const std::string& contents) {
    std::ofstream(path + ".new", std::ios::binary) << contents;
    fs::rename(path + ".new", path);
  }

  std::string tokens_;
};

// Every RPC, called with `options`; returns its status code.
std::map<std::string, absl::StatusCode> CallEveryRpc(const std::string& address,
                                                     const ClientOptions& options) {
  auto client = RewardClient::Connect(address, options);
  auto lifecycle = LifecycleClient::Create(client->channel(), options);
  std::map<std::string, absl::StatusCode> codes;
  auto code = [](const auto& result) { return result.status().code(); };
  codes["ListModels"] = code(client->ListModels());
  codes["GetModel"] = code(client->GetModel("tiny"));
  v1::ScoreEpisodeRequest episode;
  episode.mutable_model()->set_name("tiny");
  auto* steps = episode.add_episodes();
  *steps->add_steps() = testing_util::ToProto(testing_util::RandomEpisode(1, 2, 16, 1)[0],
                                              {"front", "wrist"}, false);
  codes["ScoreEpisode"] = code(client->ScoreEpisode(episode));
  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("tiny");
  *infer.add_frames() = steps->steps(0);
  codes["InferSubtask"] = code(client->InferSubtask(infer));
  codes["Score"] = code(client->OpenScoreStream(testing_util::Start("tiny")));
  codes["SetLabel"] = code(lifecycle->SetLabel("tiny", "stable", 1));
  codes["DeleteLabel"] = code(lifecycle->DeleteLabel("tiny", "nope"));
  codes["StartCanary"] = code(lifecycle->StartCanary("tiny", 1, 0.1));
  codes["Promote"] = code(lifecycle->Promote("tiny"));
  codes["Rollback"] = code(lifecycle->Rollback("tiny"));
  auto upload = lifecycle->BeginUpload("d");
  codes["UploadEpisodes"] = upload.ok() ? (*upload)->Commit().status().code() : upload.status().code();
  codes["ListDatasets"] = code(lifecycle->ListDatasets());
  codes["GetDataset"] = code(lifecycle->GetDataset("d"));
  codes["DeleteDataset"] = lifecycle->DeleteDataset("d").code();
  v1::TrainRequest train;
  train.set_model("tiny");
  train.add_datasets("d");
  codes["Train"] = code(lifecycle->Train(train));
  v1::RelabelRequest relabel;
  relabel.mutable_model()->set_name("tiny");
  relabel.set_dataset("d");
  codes["Relabel"] = code(lifecycle->Relabel(relabel));
  codes["GetJob"] = code(lifecycle->GetJob("job-000001"));
  codes["ListJobs"] = code(lifecycle->ListJobs());
  codes["WatchJob"] = code(lifecycle->WatchJob("job-000001"));
  codes["CancelJob"] = code(lifecycle->CancelJob("job-000001"));
  return codes;
}

const std::vector<std::string> kScoreRpcs = {"ListModels", "GetModel", "ScoreEpisode",
                                             "InferSubtask", "Score"};

TEST_F(SecurityTest, EveryRpcChecksTheTokenAndItsScope) {
  ServerOptions options = Options();
  options.tokens_file = tokens_;
  StartServer(options);
  ClientOptions client;
  client.deadline = absl::Seconds(10);
  client.stream_deadline = absl::Seconds(10);
  const std::map<std::string, absl::StatusCode> none = CallEveryRpc(Address(), client);
  EXPECT_EQ(none.size(), 20u);
  for (const auto& [rpc, c] : none) EXPECT_EQ(c, absl::StatusCode::kUnauthenticated) << rpc << " without a token";
  client.access_token = "wrong";
  for (const auto& [rpc, c] : CallEveryRpc(Address(), client)) {
    EXPECT_EQ(c, absl::StatusCode::kUnauthenticated) << rpc << " with a bad token";
  }
  client.access_token = kScoreToken;
  for (const auto& [rpc, c] : CallEveryRpc(Address(), client)) {
    const bool score_rpc = std::count(kScoreRpcs.begin(), kScoreRpcs.end(), rpc) > 0;
    if (score_rpc) {
      EXPECT_NE(c, absl::StatusCode::kUnauthenticated) << rpc;
      EXPECT_NE(c, absl::StatusCode::kPermissionDenied) << rpc;
    } else {
      EXPECT_EQ(c, absl::StatusCode::kPermissionDenied) << rpc << " with a score token";
    }
  }
  client.access_token = kAdminToken;
  for (const auto& [rpc, c] : CallEveryRpc(Address(), client)) {
    EXPECT_NE(c, absl::StatusCode::kUnauthenticated) << rpc;
    EXPECT_NE(c, absl::StatusCode::kPermissionDenied) << rpc;
  }
  // The label change above was made by "ops" (the audit log names the token's caller).
  EXPECT_THAT(ReadAll(models_ + "/tiny/audit.log"), ::testing::HasSubstr("\"who\":\"ops\""));
  EXPECT_THAT(ReadAll(models_ + "/tiny/audit.log"), ::testing::Not(::testing::HasSubstr(kAdminToken)));
  // Health stays open.
  auto plain = RewardClient::Connect(Address());
  EXPECT_EQ(HealthStatus(plain->channel().get()), 1);
}

TEST_F(SecurityTest, TheTokenFileIsReReadWhenItChanges) {
  ServerOptions options = Options();
  options.tokens_file = tokens_;
  StartServer(options);
  ClientOptions client;
  client.access_token = "new-token";
  auto c = RewardClient::Connect(Address(), client);
  EXPECT_EQ(c->ListModels().status().code(), absl::StatusCode::kUnauthenticated);
  absl::SleepFor(absl::Milliseconds(1100));  // the file is checked at most once per second
  std::ofstream(tokens_, std::ios::app) << "newcomer score " << TokenDigest("new-token") << "\n";
  absl::SleepFor(absl::Milliseconds(1100));
  EXPECT_TRUE(c->ListModels().ok());
}

TEST_F(SecurityTest, ANonLoopbackAddressNeedsTokensOrInsecure) {
  ServerOptions options = Options();
  options.address = "0.0.0.0:0";
  auto refused = RewardServer::Start(options);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(refused.status().message(), ::testing::HasSubstr("--tokens"));
  options.insecure = true;
  auto allowed = RewardServer::Start(options);
  EXPECT_TRUE(allowed.ok()) << allowed.status();
  allowed->reset();
  options.insecure = false;
  options.tokens_file = tokens_;
  auto with_tokens = RewardServer::Start(options);
  EXPECT_TRUE(with_tokens.ok()) << with_tokens.status();
  // A token file with a plain token instead of its digest is refused.
  std::ofstream(tokens_) << "ops admin not-a-digest\n";
  with_tokens->reset();
  EXPECT_EQ(RewardServer::Start(options).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(SecurityTest, TlsAndMutualTls) {
  MakeCertificates();
  ServerOptions options = Options();
  options.tls_cert_file = dir_ + "/server.pem";
  options.tls_key_file = dir_ + "/server.key";
  StartServer(options);
  ClientOptions tls;
  tls.deadline = absl::Seconds(5);
  tls.tls_root_certs = ReadAll(dir_ + "/ca.pem");
  EXPECT_TRUE(RewardClient::Connect(Address(), tls)->ListModels().ok());
  ClientOptions plain;
  plain.deadline = absl::Seconds(3);
  EXPECT_EQ(RewardClient::Connect(Address(), plain)->ListModels().status().code(),
            absl::StatusCode::kUnavailable);
  server_.reset();

  options.tls_client_ca_file = dir_ + "/ca.pem";
  StartServer(options);
  EXPECT_EQ(RewardClient::Connect(Address(), tls)->ListModels().status().code(),
            absl::StatusCode::kUnavailable)
      << "without a client certificate";
  ClientOptions mtls = tls;
  mtls.tls_client_cert = ReadAll(dir_ + "/client.pem");
  mtls.tls_client_key = ReadAll(dir_ + "/client.key");
  EXPECT_TRUE(RewardClient::Connect(Address(), mtls)->ListModels().ok());
  EXPECT_TRUE(RewardClient::Connect(Address(), mtls)->OpenScoreStream(testing_util::Start("tiny")).ok());
}

// The watcher alone: a changed set that checks replaces the private copy
// (its times move on), a broken key, a key that is not the certificate's and
// a CA file without a certificate are refused with the copy unchanged.
TEST_F(SecurityTest, TlsFilesAreCheckedBeforeTheyReplaceTheCopy) {
  MakeCertificates();
  MakeCertificates("2");
  const TlsFiles files{dir_ + "/live.pem", dir_ + "/live.key", dir_ + "/live_ca.pem"};
  Replace(files.cert_chain_file, ReadAll(dir_ + "/server.pem"));
  Replace(files.private_key_file, ReadAll(dir_ + "/server.key"));
  Replace(files.client_ca_file, ReadAll(dir_ + "/ca.pem"));
  // Start refuses what does not check.
  EXPECT_EQ(TlsFileWatcher::Start({files.cert_chain_file, dir_ + "/server2.key", ""}, absl::Hours(1)).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(TlsFileWatcher::Start({dir_ + "/missing.pem", files.private_key_file, ""}, absl::Hours(1)).status().code(),
            absl::StatusCode::kNotFound);
  auto watcher = TlsFileWatcher::Start(files, absl::Hours(1), dir_);
  ASSERT_TRUE(watcher.ok()) << watcher.status();
  TlsFileWatcher& w = **watcher;
  EXPECT_EQ(ReadAll(w.cert_chain_file()), ReadAll(dir_ + "/server.pem"));
  EXPECT_EQ(ReadAll(w.private_key_file()), ReadAll(dir_ + "/server.key"));
  EXPECT_EQ(ReadAll(w.client_ca_file()), ReadAll(dir_ + "/ca.pem"));
  EXPECT_EQ(fs::status(fs::path(w.cert_chain_file()).parent_path()).permissions() & fs::perms::all,
            fs::perms::owner_all);
  const auto first_time = fs::last_write_time(w.private_key_file());
  EXPECT_TRUE(w.CheckNow().ok());  // unchanged: nothing to do
  EXPECT_EQ(w.reloads(), 0);

  auto refused = [&](const std::string& why) {
    SCOPED_TRACE(why);
    EXPECT_EQ(w.CheckNow().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(w.reloads(), 0);
    EXPECT_EQ(ReadAll(w.private_key_file()), ReadAll(dir_ + "/server.key"));
    EXPECT_EQ(ReadAll(w.cert_chain_file()), ReadAll(dir_ + "/server.pem"));
  };
  Replace(files.private_key_file, "-----BEGIN PRIVATE KEY-----\nnot base64\n-----END PRIVATE KEY-----\n");
  refused("a broken key");
  Replace(files.private_key_file, ReadAll(dir_ + "/server2.key"));
  refused("the next key before its certificate");
  Replace(files.private_key_file, ReadAll(dir_ + "/server.key"));
  Replace(files.client_ca_file, "no certificate here\n");
  refused("a CA file without a certificate");
  Replace(files.client_ca_file, ReadAll(dir_ + "/ca.pem"));

  // The next set, whole: the copy is replaced, its times after the first's.
  Replace(files.private_key_file, ReadAll(dir_ + "/server2.key"));
  Replace(files.cert_chain_file, ReadAll(dir_ + "/server2.pem"));
  Replace(files.client_ca_file, ReadAll(dir_ + "/ca2.pem"));
  EXPECT_TRUE(w.CheckNow().ok());
  EXPECT_EQ(w.reloads(), 1);
  EXPECT_EQ(ReadAll(w.private_key_file()), ReadAll(dir_ + "/server2.key"));
  EXPECT_EQ(ReadAll(w.cert_chain_file()), ReadAll(dir_ + "/server2.pem"));
  EXPECT_EQ(ReadAll(w.client_ca_file()), ReadAll(dir_ + "/ca2.pem"));
  EXPECT_GT(fs::last_write_time(w.private_key_file()), first_time);
  EXPECT_EQ(fs::last_write_time(w.private_key_file()), fs::last_write_time(w.cert_chain_file()));
  const std::string copy_dir = fs::path(w.cert_chain_file()).parent_path();
  watcher->reset();
  EXPECT_FALSE(fs::exists(copy_dir)) << "the private copy outlived its watcher";
}

// A served certificate rotated on disk: new connections get the new one
// within the reload interval, without a restart, while a stream opened
// before keeps scoring on its connection; a broken file written afterwards
// is ignored and the new certificate stays in force.
TEST_F(SecurityTest, TlsCertificateRotatesWithoutARestart) {
  MakeCertificates();
  MakeCertificates("2");
  const std::string cert = dir_ + "/live.pem", key = dir_ + "/live.key";
  Replace(cert, ReadAll(dir_ + "/server.pem"));
  Replace(key, ReadAll(dir_ + "/server.key"));
  ServerOptions options = Options();
  options.tls_cert_file = cert;
  options.tls_key_file = key;
  options.tls_reload_interval = absl::Seconds(1);
  StartServer(options);
  auto trusting = [](const std::string& ca_file) {
    ClientOptions o;
    o.deadline = absl::Seconds(3);
    o.tls_root_certs = ReadAll(ca_file);
    return o;
  };
  // A fresh channel (its own credentials, so its own connection) per call.
  auto lists = [&](const std::string& ca_file) {
    return RewardClient::Connect(Address(), trusting(ca_file))->ListModels().status().code();
  };
  ASSERT_EQ(lists(dir_ + "/ca.pem"), absl::StatusCode::kOk);
  EXPECT_EQ(lists(dir_ + "/ca2.pem"), absl::StatusCode::kUnavailable);
  auto old_client = RewardClient::Connect(Address(), trusting(dir_ + "/ca.pem"));
  auto stream = old_client->OpenScoreStream(testing_util::Start("tiny"));
  ASSERT_TRUE(stream.ok()) << stream.status();
  const auto frames = testing_util::RandomEpisode(4, 2, 16, 7);
  ASSERT_TRUE((*stream)->Step(testing_util::ToProto(frames[0], {"front", "wrist"}, false)).ok());

  // Key first, then the certificate: for a moment the files do not match.
  Replace(key, ReadAll(dir_ + "/server2.key"));
  absl::SleepFor(absl::Milliseconds(1500));
  Replace(cert, ReadAll(dir_ + "/server2.pem"));
  bool rotated = false;
  for (int i = 0; i < 40 && !rotated; ++i) {
    rotated = lists(dir_ + "/ca2.pem") == absl::StatusCode::kOk;
    if (!rotated) absl::SleepFor(absl::Milliseconds(250));
  }
  ASSERT_TRUE(rotated) << "new connections never got the new certificate";
  EXPECT_EQ(lists(dir_ + "/ca.pem"), absl::StatusCode::kUnavailable) << "a new connection got the old certificate";
  for (size_t i = 1; i < frames.size(); ++i) {
    auto result = (*stream)->Step(testing_util::ToProto(frames[i], {"front", "wrist"}, false));
    EXPECT_TRUE(result.ok()) << "the stream opened before the rotation, step " << i << ": " << result.status();
  }

  Replace(key, "garbage\n");
  absl::SleepFor(absl::Seconds(3));
  EXPECT_EQ(lists(dir_ + "/ca2.pem"), absl::StatusCode::kOk) << "a broken key file reached the handshake";
}

}  // namespace
}  // namespace reds
