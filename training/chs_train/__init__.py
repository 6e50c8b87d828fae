"""Behaviour-cloning pipeline for the CHS learned policy (an EPOM-style ResNet + GRU).

Modules:
    data       -- loads and validates the `.npz` shards written by the Rust expert.
    model      -- the policy network (the exact graph that is exported to ONNX).
    train      -- truncated-BPTT behaviour cloning.
    export     -- ONNX export, ONNX Runtime parity checks, metadata, Rust replay fixture.
    replay     -- replays a fixture through ONNX Runtime (the reference for the Rust test).
    synthetic  -- a tiny data set in the shard format, for smoke tests without Rust.
"""
