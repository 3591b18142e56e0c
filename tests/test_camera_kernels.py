"""The camera chain's compiled passes (sim._camera_kernels) against the OpenCV/numpy calls
they replaced, written out here as the reference: the same images for the same seed."""
import cv2
import numpy as np
import pytest

from sim import _camera_kernels as ck
from sim import exposure as xp
from sim.camera import PRESETS, CameraModel, _encode_lut, _normal_table


def _reference_area(img, gamma):
    """Stage 1 as it was: 16-bit linear decode, INTER_AREA, scale to [0, 1], split."""
    lin = cv2.LUT(img, xp._decode_lut16(gamma))
    h, w = img.shape[0] // 2, img.shape[1] // 2
    small = cv2.resize(lin, (w, h), interpolation=cv2.INTER_AREA)
    return np.multiply(small, np.float32(1.0 / xp._U16), dtype=np.float32).transpose(2, 0, 1)


def _reference_noise_encode(sig, draws, g, r2, top, lut):
    """Noise, rounding, clipping and encoding as they were (OpenCV element-wise calls)."""
    sig = sig.copy()
    n = _normal_table().take(draws.reshape(sig.shape))
    var = cv2.max(sig, (0.0,) * 4)
    cv2.addWeighted(var, g, sig, 0.0, r2, dst=var)
    cv2.accumulateProduct(cv2.sqrt(var), n, sig)
    raw = cv2.min(cv2.add(sig, 0.0, dtype=cv2.CV_16U), (top,) * 4)
    return lut.take(raw)


@pytest.mark.parametrize("gamma", [1.0, 2.2, 1 / 0.45])
def test_area_planes_is_the_16_bit_area_mean_bit_for_bit(gamma):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (2 * 37, 2 * 53, 3), dtype=np.uint8)
    img[:10] = 255  # saturated and black blocks: the rounding's ends
    img[10:20] = 0
    out = np.empty((3, 37, 53), np.float32)
    ck.area_planes(img, xp._decode_lut16(gamma), np.float32(1.0 / xp._U16), out)
    np.testing.assert_array_equal(out, _reference_area(img, gamma))
    # A bottom-up view (the renderer's read-back) reads the same pixels.
    flipped = np.ascontiguousarray(img[::-1])
    ck.area_planes(flipped[::-1], xp._decode_lut16(gamma), np.float32(1.0 / xp._U16), out)
    np.testing.assert_array_equal(out, _reference_area(img, gamma))


def test_area_planes_mean_is_the_linear_light_average():
    """Physics, not just the old code: a 2x2 block of half black, half white gives half the
    white level in linear light (not the display value 128)."""
    img = np.zeros((2, 2, 3), np.uint8)
    img[0] = 255
    out = np.empty((3, 1, 1), np.float32)
    ck.area_planes(img, xp._decode_lut16(2.2), np.float32(1.0 / xp._U16), out)
    np.testing.assert_allclose(out.ravel(), 0.5, atol=1e-4)


@pytest.mark.parametrize("name", ["robot_qvga", "low_light", "webcam_jpeg"])
def test_noise_encode_matches_the_opencv_chain(name):
    """Same draws, same image. Tolerance: a pixel may move by 1 DN where the noisy raw
    value lies within a float32 rounding of a .5 boundary (the calls' and the loop's
    float operations may be fused differently by the CPU's vector units): at most 1 in
    10^4 pixels. On this project's machines the two are identical."""
    cam = PRESETS[name]
    fs = cam._full_scale
    rng = np.random.default_rng(1)
    sig = rng.uniform(-5, 1.1 * fs, (240, 320)).astype(np.float32)
    sig[:60] = 0.0  # black: the noise's sign decides the clip
    draws = rng.integers(0, 1 << 16, sig.size, dtype=np.uint16)
    g = np.float32(cam.gain * fs / cam.full_well_e)
    r2 = np.float32((cam.read_noise_e * g) ** 2)
    top = int(min(1.0, cam.gain) * fs)
    lut = _encode_lut(cam.gamma, cam.raw_bits)
    out = np.empty(sig.size, np.uint8)
    ck.noise_encode(sig.ravel(), np.float32(1.0), draws, _normal_table(), g, r2, top, lut, out)
    ref = _reference_noise_encode(sig, draws, float(g), float(r2), top, lut).ravel()
    diff = np.abs(out.astype(int) - ref.astype(int))
    assert diff.max() <= 1
    assert np.count_nonzero(diff) <= 1e-4 * diff.size


def test_noise_encode_without_noise_rounds_half_to_even_and_clips():
    sig = np.array([-3.0, 0.5, 1.5, 2.5, 1022.6, 5000.0], np.float32)
    out = np.empty(sig.size, np.uint8)
    lut = np.arange(1024).astype(np.uint8)  # identity modulo 256: shows the raw value
    ck.noise_encode(sig, np.float32(1.0), np.zeros(0, np.uint16), _normal_table(),
                    np.float32(0), np.float32(0), 1023, lut, out)
    np.testing.assert_array_equal(out, np.array([0, 0, 2, 2, 1023, 1023]) % 256)


def test_process_planes_equals_process_linear():
    cam = PRESETS["robot_qvga"]
    K = np.array([[290.0, 0, 159.5], [0, 290.0, 119.5], [0, 0, 1]])
    m = cam.render_margin_px(K, 320, 240)
    lin = np.random.default_rng(2).uniform(0, 1, (240 + 2 * m, 320 + 2 * m, 3)).astype(
        np.float32)
    a = cam.process_linear(lin, np.random.default_rng(5), camera_matrix=K, margin=m)
    planes = np.ascontiguousarray(lin.transpose(2, 0, 1))
    b = cam.process_planes(planes, np.random.default_rng(5), camera_matrix=K, margin=m)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="planes must be"):
        cam.process_planes(lin, np.random.default_rng(5), camera_matrix=K, margin=m)


def test_process_leaves_opencv_thread_count_as_it_was():
    cam = CameraModel(full_well_e=1000.0, bayer=True, psf_sigma_px=0.5)
    before = cv2.getNumThreads()
    cam.process(np.zeros((8, 8, 3), np.uint8), np.random.default_rng(0))
    assert cv2.getNumThreads() == before
