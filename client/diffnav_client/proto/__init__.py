"""Generated gRPC stubs of protos/diffnav/v1/diffnav.proto (protos/generate.py; do not edit)."""
