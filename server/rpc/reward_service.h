// reds.v1.RewardService over gRPC: the Score stream (a ServerBidiReactor
// that reads a message, hands it to the stream's core, score_stream.h, and
// writes the answer) and the unary ScoreEpisode and InferSubtask (run on the
// worker pool, episode_scoring.h).
//
// Thread safety: thread-safe.
#ifndef REDS_SERVER_RPC_REWARD_SERVICE_H_
#define REDS_SERVER_RPC_REWARD_SERVICE_H_

#include "reds/v1/reward.grpc.pb.h"
#include "server/rpc/call.h"

namespace reds {

class RewardServiceImpl final : public v1::RewardService::CallbackService {
 public:
  explicit RewardServiceImpl(ServiceCore* core) : core_(core) {}
  grpc::ServerBidiReactor<v1::ScoreRequest, v1::ScoreResponse>* Score(
      grpc::CallbackServerContext* context) override;
  grpc::ServerUnaryReactor* ScoreEpisode(grpc::CallbackServerContext* context,
                                         const v1::ScoreEpisodeRequest* request,
                                         v1::ScoreEpisodeResponse* response) override;
  grpc::ServerUnaryReactor* InferSubtask(grpc::CallbackServerContext* context,
                                         const v1::InferSubtaskRequest* request,
                                         v1::InferSubtaskResponse* response) override;

 private:
  ServiceCore* const core_;
};

}  // namespace reds

#endif  // REDS_SERVER_RPC_REWARD_SERVICE_H_
