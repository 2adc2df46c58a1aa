"""The blurmap command: outputs, and one clean line with exit code 2 for bad input."""

import json

import numpy as np
import pytest
import tifffile

from blurmap import BlurMap, PSFBank
from blurmap.cli import main
from blurmap.io import atomic_path, write_image


@pytest.fixture
def image_file(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "img.tif"
    tifffile.imwrite(path, rng.random((48, 64)))
    return path


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_identify_writes_all_outputs(tmp_path, image_file, capsys, monkeypatch):
    monkeypatch.setenv("BLURMAP_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "out"
    code, stdout, _ = run(capsys, "identify", image_file, "--bank", "box:1-4+box:2-3@90",
                          "--patch", "12x12", "--step", "6", "--quiet", "--out", out)
    assert code == 0 and "patches estimated" in stdout
    assert {p.name for p in out.iterdir()} == {"blurmap.npz", "label.png", "overlay.png",
                                               "confidence.png", "overview.png", "summary.json"}
    bmap = BlurMap.load(out / "blurmap.npz")
    assert bmap.patch == (12, 12) and bmap.step == (6, 6) and len(bmap.bank) == 6
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["patches"] == bmap.label.size
    assert summary["settings"]["method"] == "exact" and "score_s" in summary["timings_s"]
    assert summary["settings"]["aperture"] == "auto" and bmap.aperture is not None
    assert summary["counts"]["ambiguous"] == int(bmap.ambiguous.sum())


def test_identify_accepts_overlap_fourier_and_no_texture(tmp_path, image_file, capsys):
    out = tmp_path / "out"
    code, _, _ = run(capsys, "identify", image_file, "--bank", "gaussian:0.5-1.5:0.5",
                     "--patch", "1x20", "--overlap", "0.5", "--method", "fourier",
                     "--texture", "none", "--no-cache", "--quiet", "--out", out)
    assert code == 0
    bmap = BlurMap.load(out / "blurmap.npz")
    assert bmap.step == (1, 10) and bmap.method == "fourier" and bmap.estimated.all()


def test_identify_deblur_then_deblur_again_from_the_result(tmp_path, image_file, capsys):
    out = tmp_path / "out"
    code, _, _ = run(capsys, "identify", image_file, "--bank", "box:1-3", "--patch", "12x12",
                     "--regularize", "--deblur", "--no-cache", "--quiet", "--out", out)
    assert code == 0
    restored = tifffile.imread(out / "deblurred.tif")
    assert restored.shape == (48, 64) and restored.dtype == np.float32
    assert (out / "deblurred.png").read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["deblur"]["method"] == "sparse" and summary["deblur"]["map"] == "regularised"
    again = tmp_path / "again.tif"
    code, stdout, _ = run(capsys, "deblur", image_file, "--map", out, "--out", again)
    assert code == 0 and "restored image" in stdout
    np.testing.assert_allclose(tifffile.imread(again), restored, atol=1e-6)
    code, _, _ = run(capsys, "deblur", image_file, "--map", out / "blurmap.npz", "--method",
                     "gaussian", "--out", tmp_path / "gaussian.png")
    assert code == 0 and (tmp_path / "gaussian.png").is_file()


def test_deblur_reports_a_missing_map_or_another_image_in_one_line(tmp_path, image_file,
                                                                      capsys):
    code, _, err = run(capsys, "deblur", image_file, "--map", tmp_path, "--out",
                       tmp_path / "x.png")
    assert code == 2 and "neither a blurmap.npz" in err and len(err.strip().splitlines()) == 1
    out = tmp_path / "out"
    run(capsys, "identify", image_file, "--bank", "box:1-3", "--patch", "12", "--no-cache",
        "--quiet", "--out", out)
    other = tmp_path / "other.tif"
    tifffile.imwrite(other, np.random.default_rng(1).random((30, 30)))
    code, _, err = run(capsys, "deblur", other, "--map", out, "--out", tmp_path / "x.png")
    assert code == 2 and "not the map's" in err and not (tmp_path / "x.png").exists()


def test_bank_command_writes_bank_and_picture(tmp_path, capsys):
    code, _, _ = run(capsys, "bank", "disk:1-3", "--out", tmp_path / "b.npz", "--show",
                     tmp_path / "b.png")
    assert code == 0 and len(PSFBank.load(tmp_path / "b.npz")) == 3
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"


def test_simulate_then_identify_recovers_layout(tmp_path, capsys):
    sim = tmp_path / "sim"
    code, _, _ = run(capsys, "simulate", "camera", "--bank", "box:1,9", "--layout", "cols",
                     "--noise", "0.005", "--out", sim)
    assert code == 0
    truth = np.load(sim / "truth.npz")["label"]
    assert truth.shape == (512, 512) and set(np.unique(truth)) == {0, 1}
    out = tmp_path / "out"
    code, _, _ = run(capsys, "identify", sim / "blurred.tif", "--bank", sim / "bank.npz",
                     "--patch", "25", "--no-cache", "--quiet", "--out", out)
    bmap = BlurMap.load(out / "blurmap.npz")
    left = bmap.label[:, :8][bmap.estimated[:, :8]]
    right = bmap.label[:, 12:][bmap.estimated[:, 12:]]
    # over 20 noise seeds: 0.80..0.84 on the left, 0.99..1.0 on the right; shuffled 0.4..0.6
    assert np.mean(left == 0) > 0.75 and np.mean(right == 1) > 0.9


@pytest.mark.parametrize(("argv", "message"), [
    (["identify", "{missing}", "--bank", "box:1-3", "--patch", "5"], "no such file"),
    (["identify", "{text}", "--bank", "box:1-3", "--patch", "5"], "cannot read image"),
    (["identify", "{nan}", "--bank", "box:1-3", "--patch", "5"], "NaN or infinite"),
    (["identify", "{flat}", "--bank", "box:1-3", "--patch", "5"], "constant"),
    (["identify", "{image}", "--bank", "box:1-3", "--patch", "500"], "larger than the image"),
    (["identify", "{image}", "--bank", "box:1-3", "--patch", "1x1"], "smaller than 2 pixels"),
    (["identify", "{image}", "--bank", "box:1-3", "--patch", "5", "--step", "0"], "step"),
    (["identify", "{image}", "--bank", "box:1-3", "--patch", "5", "--overlap", "1.5"],
     "overlap"),
    (["identify", "{image}", "--bank", "wobble:1-3", "--patch", "5"], "unknown bank spec"),
    (["identify", "{image}", "--bank", "box:1-3", "--patch", "1x9", "--aperture", "on"],
     "aperture=True needs 2-D patches"),
    (["identify", "{image}", "--bank", "{zero_bank}", "--patch", "5"], "all zero"),
    (["bank", "box:1-3", "--out", "{tmp}/b.txt"], "must name a .npz"),
    (["simulate", "nonexistent_scene", "--bank", "box:1-3", "--out", "{tmp}/s"], "no such file"),
    (["simulate", "camera", "--bank", "box:1-3", "--layout", "spiral", "--out", "{tmp}/s"],
     "unknown layout"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, image_file, capsys, argv, message):
    files = {"missing": tmp_path / "nope.png", "text": tmp_path / "t.png",
             "nan": tmp_path / "nan.tif", "flat": tmp_path / "flat.tif", "image": image_file,
             "zero_bank": tmp_path / "zero.npz", "tmp": tmp_path}
    files["text"].write_text("not an image")
    tifffile.imwrite(files["nan"], np.full((20, 20), np.nan))
    tifffile.imwrite(files["flat"], np.full((20, 20), 0.5))
    np.savez(files["zero_bank"], psfs=np.zeros((1, 3, 3)))
    out = tmp_path / "out"
    argv = [a.format(**files) for a in argv]
    if argv[0] == "identify":
        argv += ["--out", str(out), "--no-cache", "--quiet"]
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_identify_regularize_writes_both_maps_and_regularize_redoes_it(tmp_path, image_file,
                                                                       capsys):
    out = tmp_path / "out"
    code, _, _ = run(capsys, "identify", image_file, "--bank", "box:1-3", "--patch", "9",
                     "--step", "4", "--no-cache", "--quiet", "--regularize", "--out", out)
    assert code == 0
    assert {"label.png", "label_raw.png", "confidence.png", "before_after.png"} <= {
        p.name for p in out.iterdir()}
    bmap = BlurMap.load(out / "blurmap.npz")
    assert bmap.regularization is not None and (bmap.label >= 0).all()
    raw = bmap.raw()
    assert raw.regularization is None and (raw.label == -1).any() == (~raw.mask).any()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["regularization"]["smoothness"] == bmap.regularization["smoothness"]
    again = tmp_path / "again"
    code, stdout, _ = run(capsys, "regularize", out, "--smoothness", "0", "--out", again)
    assert code == 0 and "regularised map" in stdout
    zero = BlurMap.load(again / "blurmap.npz")
    est = raw.estimated
    np.testing.assert_array_equal(zero.label[est], raw.label[est])  # no smoothing: raw labels
    code, _, err = run(capsys, "identify", image_file, "--bank", "box:1-3", "--patch", "9",
                       "--regularize", "lots", "--out", tmp_path / "bad")
    assert code == 2 and "--regularize takes a number" in err


def test_inspect_draws_the_patch_at_a_pixel(tmp_path, image_file, capsys):
    out = tmp_path / "out"
    run(capsys, "identify", image_file, "--bank", "box:1-3", "--patch", "9", "--step", "4",
        "--no-cache", "--quiet", "--out", out)
    code, stdout, _ = run(capsys, "inspect", out, "--at", "20,30")
    assert code == 0 and "patch (" in stdout
    assert (out / "inspect_20_30.png").stat().st_size > 0
    code, _, err = run(capsys, "inspect", out, "--at", "200,30")
    assert code == 2 and "outside the image" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(capsys, "inspect", tmp_path, "--at", "1,1")
    assert code == 2 and "holds no blurmap.npz" in err
    (out / "summary.json").write_text(json.dumps({"image": str(tmp_path / "gone.tif")}))
    code, _, err = run(capsys, "inspect", out, "--at", "1,1")
    assert code == 2 and "pass it with --image" in err


def test_usage_errors_exit_2_without_traceback(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["identify", "x.png", "--bank", "box:1-3", "--patch", "big", "--out", "o"])
    assert stop.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_interrupted_write_leaves_no_file(tmp_path):
    target = tmp_path / "result.npz"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_written_files_get_the_mode_of_a_plain_open(tmp_path):
    plain, atomic = tmp_path / "plain.txt", tmp_path / "atomic.txt"
    plain.write_text("x")
    with atomic_path(atomic) as tmp:
        tmp.write_text("x")
    assert atomic.stat().st_mode == plain.stat().st_mode


def test_failed_image_write_leaves_no_file(tmp_path, monkeypatch):
    def write_half_then_fail(path, image, **kwargs):
        path.write_bytes(b"\x89PNG half")
        raise OSError("disk full")

    monkeypatch.setattr("blurmap.io.iio.imwrite", write_half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        write_image(tmp_path / "x.png", np.zeros((4, 4)))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_demo_reports_accuracy_and_writes_pictures(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("BLURMAP_CACHE", str(tmp_path / "cache"))
    code, stdout, _ = run(capsys, "demo", "--out", tmp_path / "demo", "--quiet")
    assert code == 0
    share = float(stdout.split("demo: ")[1].split(" %")[0])
    assert share > 65  # 68..72 over 20 noise seeds; the periodic model 41..44
    assert {"label.png", "overlay.png", "truth.png", "blurmap.npz", "summary.json"} <= {
        p.name for p in (tmp_path / "demo").iterdir()}
