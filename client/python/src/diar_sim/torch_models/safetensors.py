"""Reading safetensors files without the ``safetensors`` package."""

import json
import struct

import torch

ST_DTYPES = {"F32": torch.float32, "F64": torch.float64, "F16": torch.float16, "BF16": torch.bfloat16}


def read_safetensors(path, with_data=False):
    """name -> shape (or tensor): 8-byte little-endian header length, JSON header, raw data."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        header.pop("__metadata__", None)
        if not with_data:
            return {k: tuple(v["shape"]) for k, v in header.items()}
        data = f.read()
    out = {}
    for k, v in header.items():
        a, b = v["data_offsets"]
        t = torch.frombuffer(bytearray(data[a:b]), dtype=ST_DTYPES[v["dtype"]]) if b > a else torch.empty(0)
        out[k] = t.reshape(v["shape"]).float()
    return out
