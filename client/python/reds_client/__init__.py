"""reds_client: a thin Python client of the REDS reward server (reds.v1).

Start here. One Client holds one gRPC channel (to one server or, with a list
of addresses and round_robin, to several replicas); a Session is one Score
stream, i.e. one episode scored step by step:

    import numpy as np
    import reds_client

    client = reds_client.Client("127.0.0.1:50051", token=None)
    with client.session("drawer_open", label="stable", monotonic=True) as session:
        frame = np.zeros((session.frame_size, session.frame_size, 3), np.uint8)
        result = session.step({"front": frame, "wrist": frame})
        print(result.reward, result.subtask, result.subtask_instruction)
        session.reset()                                  # a new episode, step_index 0 again

    scores = client.score_episode("drawer_open", steps)  # one call for a whole episode
    client.infer_subtask("drawer_open", steps[-4:])
    client.list_models()

Frames are numpy uint8 arrays (H, W, 3) in R-G-B order (OpenCV reads B-G-R:
convert with cv2.cvtColor(img, cv2.COLOR_BGR2RGB)), or PNG/JPEG bytes; one
per camera as a dict {camera: frame} or a list in Session.cameras order.

Every failure is a RedsError with .code (a grpc.StatusCode) and .message.
A session whose stream dies with UNAVAILABLE reopens itself on the next step;
that step's result has episode_restarted=True.

The generated messages (reds.v1.reward_pb2, reward_pb2_grpc) are made at build
time into build/client/python (client/python/CMakeLists.txt), next to a copy
of this package: put that folder on PYTHONPATH. The client's classes load on
first use; reds_client.dataset (the dataset writer, docs/DATASET_FORMAT.md)
needs numpy alone and imports from the source tree too.
"""

import importlib

# The gRPC client loads on first use (PEP 562), so that reds_client.dataset
# (numpy only) imports where grpc or the generated stubs are missing.
_LAZY = {
    "Client": "reds_client._client", "channel_target": "reds_client._client",
    "resize_frame": "reds_client._frames", "Session": "reds_client._session",
    "EpisodeScores": "reds_client._types", "ModelInfo": "reds_client._types",
    "RedsError": "reds_client._types", "SessionInfo": "reds_client._types",
    "StepResult": "reds_client._types", "SubtaskResult": "reds_client._types",
    "VersionInfo": "reds_client._types",
}

__all__ = [
    "Client", "Session", "RedsError", "StepResult", "SessionInfo", "EpisodeScores",
    "SubtaskResult", "ModelInfo", "VersionInfo", "channel_target", "resize_frame",
]


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'reds_client' has no attribute '{name}'")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
