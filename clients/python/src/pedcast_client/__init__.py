"""pedcast_client: a Python client of pedcast's gRPC API (proto/pedcast/v1/predictor.proto).

    from pedcast_client import Client
    with Client("127.0.0.1:50051") as client:
        forecast = client.predict(scene, model="linear", seed=7)   # scene: a REST body, {"frames": [...]}
        forecast.samples.shape                                     # (pedestrians, samples, 12, 2)

Scenes go in as the REST API takes them and forecasts come back as numpy arrays; every call survives the loss of
the replica behind the address (docs/deploy.md, "Clients that survive a replica loss"). `pb` and `rpc` are the generated
modules, for what this wrapper does not cover.
"""

from ._client import Client
from ._convert import Forecast, Gaussians, ModelInfo, Modes, Worlds
from ._errors import LostError, PedcastError, Violation
from ._plot import plot as plot
from ._seed import seed_for
from ._session import Session
from ._session_core import ConflictScores, ModelScores, ModeScores, SceneAnswer, SessionStats, WarmingUp
from ._stream import ForecastStream
from .proto import predictor_pb2 as pb
from .proto import predictor_pb2_grpc as rpc

__version__ = "0.1.0"

__all__ = [
    "Client", "ForecastStream", "Forecast", "Gaussians", "ModelInfo", "Modes", "Worlds", "LostError", "PedcastError",
    "Violation", "seed_for", "ConflictScores", "ModelScores", "ModeScores", "SceneAnswer", "Session", "SessionStats", "WarmingUp", "pb",
    "rpc", "__version__",
]
