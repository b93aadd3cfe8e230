# Type stubs of the extension module (python/src/lib.rs). The public API is medsurf/__init__.py.
from typing import Optional, Sequence

import numpy as np

__version__: str

class InputError(ValueError): ...
class OptionError(ValueError): ...

class BatchPlan:
    def __len__(self) -> int: ...
    def tasks(self) -> list[tuple[int, str, str]]: ...
    def finish(self, results: list[tuple[int, Optional[str]]], interrupted: bool) -> str: ...
    def failed(self, j: int, error: str) -> str: ...

def options(preset: str, overrides: str) -> str: ...
def presets() -> tuple[list[str], str]: ...
def phantoms() -> list[tuple[str, str]]: ...
def extract_array(
    volume: np.ndarray,
    dtype: str,
    big_endian: bool,
    dims: tuple[int, int, int],
    affine: Optional[list[list[float]]],
    spacing: Optional[list[float]],
    origin: Optional[list[float]],
    direction: Optional[list[list[float]]],
    frame: str,
    slice_positions: Optional[list[float]],
    names: Optional[dict[int, str]],
    preset: str,
    overrides: str,
    details: str,
) -> tuple[list[dict], str]: ...
def run(input: str, output: Optional[str], report_path: Optional[str], preset: str, overrides: str) -> str: ...
def read(
    source: str, preset: str, overrides: str
) -> tuple[np.ndarray, list[int], list[list[float]], Optional[list[float]], list[tuple[int, str]], str]: ...
def batch_plan(
    set: str, out_dir: str, preset: str, overrides: str, format: str, force: bool, shard: Optional[str]
) -> BatchPlan: ...
def batch_case(payload: str, threads: int) -> str: ...
def batch_run(
    set: str,
    out_dir: str,
    preset: str,
    overrides: str,
    format: str,
    jobs: Optional[int],
    force: bool,
    shard: Optional[str],
    max_memory: Optional[str],
) -> str: ...
