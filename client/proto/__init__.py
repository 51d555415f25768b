"""Generated protobuf and gRPC code for protos/graspd/v1/graspd.proto; do not edit.

Regenerate with ``tools/gen_protos.sh``. Import the messages as
``from graspd.client.proto.graspd.v1 import graspd_pb2`` (protobuf only) and the service
stubs as ``from graspd.client.proto.graspd.v1 import graspd_pb2_grpc`` (needs grpcio).
"""
