"""`stainbake bench drops --footprint` times the drops as a bake with rivulets runs them: with
dirt and the streak sink, and each kernel of the step on its own."""

from benchmarks import bench_drops


def test_bench_drops_footprint_times_each_kernel_and_keeps_the_dirt_ledger(tmp_path):
    out = tmp_path / "drops.md"
    assert bench_drops.run(["--devices", "cpu", "--sizes", "300", "--steps", "3", "--warmup", "2",
                            "--footprint", "--fine-cell", "0.004", "--kernel-steps", "2",
                            "--mesh", str(tmp_path / "absent.obj"), "--out", str(out)]) == 0
    text = out.read_text()
    assert "with dirt and the streak sink" in text
    header = [l for l in text.splitlines() if l.startswith("| device | drops | order | ") and "dirt ledger" in l][0]
    row = [l for l in text.splitlines() if l.startswith("| cpu | 300 | Morton | ")][-1]
    assert [l for l in text.splitlines() if l.startswith("| cpu | 300 | random | ")]   # both orders timed
    names = [c.strip() for c in header.split("|")[4:-2]]
    times = [float(c) for c in row.split("|")[4:-2]]
    assert {"dirt_cover", "dirt_exchange", "dirt_settle"} <= set(names)
    assert len(times) == len(names) and all(t > 0 for t in times)
    assert float(row.split("|")[-2]) < 1e-9                  # the dirt ledger closes


def test_bench_drops_refuses_a_fine_cell_of_zero_in_one_line(capsys):
    import pytest

    with pytest.raises(SystemExit) as exit_:
        bench_drops.run(["--footprint", "--fine-cell", "0", "--out", ""])
    assert exit_.value.code == 2
    assert "--fine-cell must be a positive length" in capsys.readouterr().err.strip().splitlines()[-1]
