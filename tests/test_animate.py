"""`flexbee animate`: a GIF of a flight from its log.csv, written atomically, never over a file not its own."""

import numpy as np
import pytest
from PIL import Image

from flexbee_opt.cli import main
from flexbee_opt.plotting.animation import GIF_COMMENT, FlightFrames, frame_rows, is_own_animation


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight")
    assert main(["simulate", "transition", "--conditions", "lab", "--duration", "2.4", "--out", str(out),
                 "--no-figures", "--no-progress"]) == 0
    return out


def test_frames_sample_the_flight_at_the_gif_rate():
    t = np.arange(0.0, 3.0, 0.02)
    rows = frame_rows(t, fps=10.0)
    assert rows[0] == 0 and rows[-1] == len(t) - 1
    assert np.allclose(np.diff(t[rows[:-1]]), 0.1)  # one frame a tenth of a flight second
    assert np.allclose(np.diff(t[frame_rows(t, fps=10.0, speed=2.0)[:-1]]), 0.2)
    with pytest.raises(ValueError, match="fps"):
        frame_rows(t, fps=0.0)


def test_animate_writes_a_gif_of_the_flight_and_overwrites_only_its_own(run_dir, tmp_path, capsys):
    gif = tmp_path / "flight.gif"
    assert main(["animate", str(run_dir), "--out", str(gif), "--fps", "5", "--dpi", "30"]) == 0
    frames = FlightFrames.read(run_dir / "log.csv")
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == len(frame_rows(frames.t, 5.0))
        assert image.info["comment"] == GIF_COMMENT
        first = np.asarray(image.convert("RGB"))
        image.seek(image.n_frames - 1)
        last = np.asarray(image.convert("RGB"))
    assert (first != last).any()  # the scene moves: the nozzles bend into the grasp shape from t = 2 s
    assert frames.position_est is not None and not np.allclose(frames.position_est, frames.position)  # lab: estimated
    assert is_own_animation(gif)
    plain = tmp_path / "plain"
    plain.write_text("")
    assert gif.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777  # as any file written, not the temp's 0600
    # its own: replaced; --until shortens it, --perch draws a pipe (not in the log)
    assert main(["animate", str(run_dir), "--out", str(gif), "--fps", "5", "--dpi", "30", "--until", "1.0",
                 "--perch", "perch_pipe"]) == 0
    with Image.open(gif) as image:
        assert image.n_frames == len(frame_rows(frames.t[frames.t <= 1.0 + 1e-9], 5.0)) == 6
    assert not list(tmp_path.glob(".flight*"))  # no temporary file left behind
    foreign = tmp_path / "mine.gif"
    Image.new("RGB", (4, 4)).save(foreign)
    before = foreign.read_bytes()
    capsys.readouterr()
    assert main(["animate", str(run_dir), "--out", str(foreign), "--dpi", "30"]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err and foreign.read_bytes() == before


def test_animate_names_what_is_wrong(tmp_path, capsys):
    assert main(["animate", str(tmp_path)]) == 2
    assert "log.csv does not exist" in capsys.readouterr().err
    (tmp_path / "log.csv").write_text("t,x\n0,1\n0.02,1\n")
    assert main(["animate", str(tmp_path)]) == 2
    assert "missing columns" in capsys.readouterr().err
