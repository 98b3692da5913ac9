"""The generated protobuf (`predictor_pb2`) and gRPC (`predictor_pb2_grpc`) modules of proto/pedcast/v1/predictor.proto.

Committed, and written by clients/python/generate_stubs.py only (its `--check` runs in the tests): edit the proto and
run the script, never these files.
"""
