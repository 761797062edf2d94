"""Loading files never runs code from them, and never decodes a raster over the size limit.

* Training checkpoints load with ``torch.load(weights_only=True)``: a pickle whose ``__reduce__``
  would run a command is refused, and the command does not run.
* The node loads TorchScript only through ``load_exported`` on the configured ``model_path``;
  a ``torch.save`` pickle (even a malicious one) given there is refused without unpickling it.
* Map loading reads the size from the header and refuses too large rasters before decoding
  (GeoTIFFs are read window by window; decoding one whole is refused over the limit).
"""

from __future__ import annotations

import ast
from pathlib import Path
import struct
from typing import Any
import zlib

import cv2
import numpy as np
import pytest

from bevrender_ros.map_loading import load_map
from bevrender_ros.map_writers import save_geotiff, save_image_yaml
from bevrender_ros.maps import GeoMap, MapError

torch = pytest.importorskip('torch')

PACKAGE = Path(__file__).resolve().parents[1] / 'bevrender_ros'


class WritesMarker:
    """Unpickling this calls ``Path.write_text(marker, 'pwned')``: code execution on load."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (self.marker, 'pwned'))


def malicious_checkpoint(path: Path, marker: Path) -> Path:
    torch.save({'format': 'bevrender_ros.checkpoint', 'model': {},
                'payload': WritesMarker(marker)}, path)
    return path


def test_the_payload_really_executes_with_a_plain_unpickle(tmp_path: Path) -> None:
    """The crafted file is a real attack: the unsafe loader runs it (the tests below mean it)."""
    marker = tmp_path / 'marker'
    path = malicious_checkpoint(tmp_path / 'evil.pt', marker)
    torch.load(path, weights_only=False)
    assert marker.read_text() == 'pwned'


def test_training_checkpoints_refuse_pickled_code(tmp_path: Path) -> None:
    from bevrender_ros.training.checkpoints import load_checkpoint
    marker = tmp_path / 'marker'
    path = malicious_checkpoint(tmp_path / 'evil.pt', marker)
    with pytest.raises(Exception, match='(?i)weights_only|unsupported global|unpickl'):
        load_checkpoint(path)
    assert not marker.exists()


def test_every_torch_load_in_the_package_is_weights_only() -> None:
    """No ``torch.load`` without ``weights_only=True`` and no pickle / jit.load elsewhere."""
    calls = []
    for source in PACKAGE.rglob('*.py'):
        tree = ast.parse(source.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                owner = node.func.value
                name = f'{getattr(owner, "id", getattr(owner, "attr", "?"))}.{node.func.attr}'
                if name == 'torch.load':
                    kw = {k.arg: k.value for k in node.keywords}
                    assert isinstance(kw.get('weights_only'), ast.Constant) and \
                        kw['weights_only'].value is True, f'{source}:{node.lineno}'
                    calls.append(f'{source.name}:{node.lineno}')
                assert name not in ('pickle.load', 'pickle.loads', 'dill.load'), \
                    f'{source}:{node.lineno}: {name}'
                if node.func.attr == 'load' and name == 'jit.load':
                    assert source.name == 'export.py', f'{source}:{node.lineno}: jit.load'
    assert calls, 'no torch.load found at all: this test looks in the wrong place'


def test_load_exported_refuses_a_torch_save_pickle_without_running_it(tmp_path: Path) -> None:
    from bevrender_ros.model.export import load_exported, ModelLoadError
    from bevrender_ros.model.renderer import ModelRenderer
    marker = tmp_path / 'marker'
    path = malicious_checkpoint(tmp_path / 'model.pt', marker)
    with pytest.raises(ModelLoadError, match='not a loadable TorchScript'):
        load_exported(path)
    with pytest.raises(ModelLoadError):
        ModelRenderer.load(path)
    assert not marker.exists()


def test_the_node_loads_the_model_only_from_model_path(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """The renderer factory passes the configured path to load_exported and nothing else."""
    from bevrender_ros.model import renderer as renderer_mod
    from bevrender_ros.renderers import make_renderer
    seen: list[Path] = []

    def fake_load(path: Any, *_a: Any, **_k: Any) -> Any:
        seen.append(Path(path))
        raise renderer_mod.ModelLoadError('stop here')
    monkeypatch.setattr(renderer_mod, 'load_exported', fake_load)
    with pytest.raises(renderer_mod.ModelLoadError):
        make_renderer('bevrender', [], tmp_path / 'configured.ts')
    assert seen == [tmp_path / 'configured.ts']
    with pytest.raises(ValueError, match='needs --model'):
        make_renderer('bevrender', [], None)


# --- maps ----------------------------------------------------------------------------------------
def small_map() -> GeoMap:
    img = np.random.default_rng(0).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    return GeoMap.create(img, 0.5, (500000.0, 4000000.0), 'EPSG:32617')


def test_geotiff_over_the_limit_is_never_decoded_whole(tmp_path: Path) -> None:
    # GeoTIFFs are read window by window: loading reads headers only, and the whole raster at
    # once is refused over the limit before any pixel is decoded.
    save_geotiff(tmp_path / 'map.tif', small_map())
    assert np.asarray(load_map(tmp_path / 'map.tif', max_pixels=4800).image).shape == (60, 80, 3)
    big = load_map(tmp_path / 'map.tif', max_pixels=4799)
    assert big.width_px == 80 and big.image.cache_info()['misses'] == 0
    with pytest.raises(MapError, match='all 80 x 60 px at once exceeds the limit of 4799 pixels'):
        np.asarray(big.image)
    assert big.image.cache_info()['misses'] == 0


def _png_claiming(png: bytes, width: int, height: int) -> bytes:
    raw = bytearray(png)
    ihdr = raw[12:29]
    ihdr[4:12] = struct.pack('>II', width, height)
    raw[12:29] = ihdr
    raw[29:33] = struct.pack('>I', zlib.crc32(bytes(ihdr)) & 0xFFFFFFFF)
    return bytes(raw)


def test_png_map_whose_header_claims_a_huge_size_is_refused_before_decoding(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A 2 KB PNG that says 100000 x 100000 px (a decompression bomb) never reaches imread."""
    save_image_yaml(tmp_path / 'map.yaml', small_map())
    png = (tmp_path / 'map.png').read_bytes()
    (tmp_path / 'map.png').write_bytes(_png_claiming(png, 100_000, 100_000))
    imread_calls: list[Any] = []
    real_imread = cv2.imread
    monkeypatch.setattr(cv2, 'imread', lambda *a: imread_calls.append(a) or real_imread(*a))
    with pytest.raises(MapError, match='exceeds the limit|not a readable image'):
        load_map(tmp_path / 'map.yaml')
    with pytest.raises(MapError, match='exceeds the limit of 1000 pixels'):
        (tmp_path / 'map.png').write_bytes(png)
        load_map(tmp_path / 'map.yaml', max_pixels=1000)
    assert imread_calls == []
