"""protoc layout: the proto package graspd.v1 lives in graspd.client.proto.graspd.v1."""
