import cv2
import numpy as np
import pytest

from vatools.errors import DatasetError
from vatools.loaders.folder import FolderLoader
from vatools.schema import load_frame, sample_differences
from vatools.synthetic import default_camera, make_scene, scene_samples
from vatools.synthetic.benchmark import write_benchmark


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "syn"
    return write_benchmark(root, scenes=3, seed=5, width=224, height=128, video=True, workers=1)


def test_round_trip_all_fields(small_dataset):
    loaded = FolderLoader(small_dataset)
    camera = default_camera(224, 128)
    expected = []
    for i in range(3):
        scene = make_scene(5, i)
        refs = {t: str(small_dataset / "frames" / scene.name / f"{t:04d}.jpg") for t in range(0, 101, 5)}
        expected += scene_samples(scene, camera=camera, frame_refs=refs)
    assert loaded.tokens() == [s.token for s in expected]
    for s in expected:
        got = loaded.get(s.token)
        assert sample_differences(got, s) == [], s.token
    assert len(expected[0].history_frames) == 4 and len(expected[0].future_frames) == 8


def test_frames_are_images_and_clips_exist(small_dataset):
    s = FolderLoader(small_dataset).get(FolderLoader(small_dataset).tokens()[0])
    img = load_frame(s.history_frames[-1])
    assert img.shape == (128, 224, 3) and img.dtype == np.uint8
    cap = cv2.VideoCapture(str(small_dataset / "clips" / f"{s.scene}.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 21  # 10 s at 2 Hz, ticks 0..100 every 5


def test_same_seed_byte_identical(tmp_path, small_dataset):
    again = write_benchmark(tmp_path / "again", scenes=3, seed=5, width=224, height=128, video=True, workers=2)
    for rel in ["index.parquet", "dataset.json", *[p.relative_to(again).as_posix()
                                                   for p in (again / "frames").rglob("*.jpg")]]:
        assert (again / rel).read_bytes() == (small_dataset / rel).read_bytes(), rel


def test_splits(small_dataset):
    # scene indices 0-2 are all train (index % 10 < 7)
    assert len(FolderLoader(small_dataset, split="train")) == len(FolderLoader(small_dataset))
    assert len(FolderLoader(small_dataset, split="test")) == 0
    with pytest.raises(ValueError, match="unknown split"):
        FolderLoader(small_dataset, split="nope")


def test_missing_and_corrupt_frames(tmp_path, small_dataset):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(small_dataset, root)
    loader = FolderLoader(root)
    tokens = loader.tokens()
    victim = loader.get(tokens[0]).history_frames[0]  # frame of keyframe 0: only in the first anchor's history
    (root / "frames" / loader.get(tokens[0]).scene / "0000.jpg").unlink()
    with pytest.raises(DatasetError) as info:
        FolderLoader(root).get(tokens[0])
    assert info.value.token == tokens[0] and info.value.path == victim and "not found" in str(info.value)
    with pytest.raises(DatasetError):
        list(FolderLoader(root))  # raise is the default
    skipping = FolderLoader(root, on_error="skip")
    samples = list(skipping)
    assert len(samples) == len(tokens) - 1
    assert [(f.token, f.path) for f in skipping.failures] == [(tokens[0], victim)]
    # a corrupt (non-image) frame: found by the header check
    frame = loader.get(tokens[5]).future_frames[-1]
    with open(frame, "wb") as f:
        f.write(b"garbage")
    skipping = FolderLoader(root, on_error="skip")
    list(skipping)
    bad = {f.token: f.reason for f in skipping.failures}
    assert bad[tokens[0]] == "frame file not found"
    assert any("bad header" in r for r in bad.values())
    assert len(skipping.failures) > 1  # every sample that uses that frame is reported


def test_truncated_jpeg_found_by_decode(tmp_path, small_dataset):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(small_dataset, root)
    token = FolderLoader(root).tokens()[0]
    frame = FolderLoader(root).get(token).history_frames[-1]
    data = open(frame, "rb").read()
    open(frame, "wb").write(data[:20])  # header intact, image data gone
    FolderLoader(root).get(token)  # the cheap header check passes
    with pytest.raises(DatasetError, match="truncated"):
        FolderLoader(root, verify="decode").get(token)
    # cut to a third: OpenCV still decodes it (grey below), the missing end-of-image marker gives it away
    open(frame, "wb").write(data[:len(data) // 3])
    import cv2

    assert cv2.imread(str(frame)) is not None
    with pytest.raises(DatasetError, match="truncated"):
        FolderLoader(root, verify="decode").get(token)


def test_ten_hz_frames(tmp_path):
    root = write_benchmark(tmp_path / "hz10", scenes=1, seed=5, fps=10, width=160, height=96, workers=1)
    s = FolderLoader(root).get(FolderLoader(root).tokens()[0])
    assert s.frame_dt_s == pytest.approx(0.1)
    assert len(s.history_frames) == 4 and len(s.future_frames) == 40
    assert s.future_frames[0].endswith("0016.png") or s.future_frames[0].endswith("0016.jpg")


def test_refuses_to_overwrite(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "file").write_text("keep")
    with pytest.raises(FileExistsError):
        write_benchmark(tmp_path / "x", scenes=1)
    assert (tmp_path / "x" / "file").read_text() == "keep"


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="dataset.json"):
        FolderLoader(tmp_path)
