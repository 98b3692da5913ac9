//! The wire: how the core's types are spelled on each transport, and nothing else. JSON (`json`: the answer written
//! by hand for speed, and the lenient readers of a scene: integers as JSON Schema's, objects only), protobuf
//! (`protobuf`: `pedcast.v1` both ways, errors as `google.rpc.Status`), the REST error envelope and batch body, and
//! the Open Inference Protocol's metadata and REST bodies (`v2`). The adapters above translate requests with it; the core
//! below never sees serde_json, tonic or prost (`scripts/layers.py` fails if it does).

pub mod json;
pub mod protobuf;
pub mod scene_json;
pub mod v2;

pub use scene_json::BatchRequest;
