"""The data maps' images (issue 18, item 5): 16-bit grey PNGs, and one reader for 8- and 16-bit
maps (and a user's colour or palette texture)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from stainbake.asset.export import encode_png
from stainbake.asset.images import data_image, metallic_roughness, read_data_map, to_16bit


def png_header(data: bytes) -> tuple[int, int]:
    """(bit depth, colour type) from a PNG's IHDR chunk."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return data[24], data[25]


@pytest.fixture
def field():
    y, x = np.mgrid[0:48, 0:300]
    return np.clip(0.5 + 0.45 * np.sin(x / 40.0) * np.cos(y / 17.0), 0, 1)


def test_an_8_and_a_16_bit_map_read_alike(field, tmp_path):
    eight = Image.fromarray(np.rint(field * 255).astype(np.uint8), "L")
    sixteen = data_image(field)
    assert sixteen.mode == "I;16"
    eight.save(tmp_path / "8.png")
    sixteen.save(tmp_path / "16.png")
    assert png_header((tmp_path / "16.png").read_bytes()) == (16, 0)          # 16-bit greyscale
    assert png_header((tmp_path / "8.png").read_bytes()) == (8, 0)
    read = {name: read_data_map(source) for name, source in
            {"8": tmp_path / "8.png", "16": tmp_path / "16.png", "8 image": eight, "16 image": sixteen,
             "16 as I": sixteen.convert("I"), "RGB": eight.convert("RGB"), "RGBA": eight.convert("RGBA"),
             "LA": eight.convert("LA"), "P": eight.convert("RGB").convert("P", palette=Image.ADAPTIVE)}.items()}
    for name, values in read.items():
        assert values.shape == field.shape and values.dtype == np.float64, name
        assert values.min() >= 0 and values.max() <= 1, name
    for name in ("8", "16", "8 image", "16 image", "16 as I", "RGB", "RGBA", "LA"):
        assert np.abs(read[name] - read["16"]).max() <= 1 / 255, name
    assert np.abs(read["P"] - read["16"]).max() < 0.05          # an adaptive palette: near, not exact
    assert np.abs(read["16"] - field).max() <= 0.5 / 65535 + 1e-12            # 16 bits keep the field
    assert len(np.unique(read["16"])) > 256 >= len(np.unique(read["8"]))


def test_the_reader_clamps_and_reads_big_endian_and_float():
    values = np.array([[0.0, 0.25, 1.0]])
    big = Image.frombytes("I;16B", (3, 1), to_16bit(values).astype(">u2").tobytes())
    assert np.abs(read_data_map(big) - values).max() <= 0.5 / 65535
    assert np.allclose(read_data_map(Image.fromarray(np.array([[-0.5, 0.5, 2.0]], np.float32), "F")), [[0, 0.5, 1]])


def test_data_maps_encode_as_16_bit_png_and_colour_as_8_bit(field):
    data = encode_png(data_image(field), "dirt")
    assert png_header(data) == (16, 0)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(data))), to_16bit(field))
    albedo = Image.fromarray(np.dstack([np.rint(field * 255).astype(np.uint8)] * 3), "RGB")
    assert png_header(encode_png(albedo, "albedo")) == (8, 2)


def test_the_glb_metallic_roughness_is_the_roughness_map_rounded(field):
    rough = to_16bit(field)
    image = metallic_roughness(rough, np.full(field.shape, 64, np.uint8))
    mr = np.asarray(image)
    assert image.mode == "RGB" and mr.dtype == np.uint8
    assert np.array_equal(mr[..., 1], np.rint(field * 255).astype(np.uint8))
    assert not mr[..., 0].any() and (mr[..., 2] == 64).all()
