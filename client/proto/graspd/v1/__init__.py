"""Generated code for graspd/v1/graspd.proto (tools/gen_protos.sh); do not edit."""
