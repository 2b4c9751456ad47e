"""File I/O shared by every stage: atomic writes, JSON, schemas."""

from pointglip_data.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text
from pointglip_data.io.jsonio import dumps_json, read_json, write_json

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "dumps_json", "read_json", "write_json"]
