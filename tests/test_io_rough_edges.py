"""Rough edges of input and output: PCD headers and labels, a semantic BKI method file alone, `tibki eval`
with a folder of PCD files, its JSON and tables, and the README's parameter table against MapConfig."""
import dataclasses
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tibki import ConfigError, InputWarning, MapConfig, ScanError
from tibki.run.cli import app
from tibki.readers import PcdFolder

from dataset_writers import write_pcd
from original_configs import SBKI_METHOD, write_config

runner = CliRunner()
README = Path(__file__).resolve().parents[1] / "README.md"


def ascii_pcd(path, rows, types="F F F U", viewpoint="0 0 0 1 0 0 0"):
    """An ASCII PCD (x y z label) with the given data lines; viewpoint None writes no VIEWPOINT line."""
    view = f"VIEWPOINT {viewpoint}\n" if viewpoint is not None else ""
    path.write_text(f"VERSION 0.7\nFIELDS x y z label\nSIZE 4 4 4 4\nTYPE {types}\nCOUNT 1 1 1 1\n"
                    f"WIDTH {len(rows)}\nHEIGHT 1\n{view}POINTS {len(rows)}\nDATA ascii\n"
                    + "".join(row + "\n" for row in rows))
    return path


# --- 1. PCD viewpoint and trailing bytes ----------------------------------------------------------------------

def test_pcd_without_viewpoint_warns_once_per_folder(tmp_path):
    (tmp_path / "scans").mkdir()
    for i in (1, 2, 3):
        ascii_pcd(tmp_path / "scans" / f"scan_{i}.pcd", ["1 2 3 1"], viewpoint=None)
    folder = PcdFolder(tmp_path / "scans")
    with pytest.warns(InputWarning) as caught:
        scans = list(folder)
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "scan_1.pcd' has no VIEWPOINT line" in message and "origin" in message
    assert "add a line VIEWPOINT tx ty tz qw qx qy qz" in message
    np.testing.assert_array_equal(scans[2].pose, np.eye(4))
    (tmp_path / "posed").mkdir()
    ascii_pcd(tmp_path / "posed" / "scan_1.pcd", ["1 2 3 1"], viewpoint="1 0 0 1 0 0 0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert PcdFolder(tmp_path / "posed")[0].pose[0, 3] == 1.0


def test_binary_pcd_with_trailing_bytes_warns_with_the_count(tmp_path):
    points = np.arange(30, dtype=np.float32).reshape(10, 3)
    (tmp_path / "scans").mkdir()
    write_pcd(tmp_path / "scan.pcd", points, (0, 0, 0, 1, 0, 0, 0))
    data = (tmp_path / "scan.pcd").read_bytes()
    for i in (1, 2):
        (tmp_path / "scans" / f"scan_{i}.pcd").write_bytes(data + bytes(100))
    with pytest.warns(InputWarning, match=r"scan_1.pcd': 100 bytes after the 10 points its header declares, "
                                          r"all zeros") as caught:
        np.testing.assert_array_equal(PcdFolder.read(tmp_path / "scans" / "scan_1.pcd").points, points)
    assert len(caught) == 1
    with pytest.warns(InputWarning, match="said once for the folder") as caught:
        list(PcdFolder(tmp_path / "scans"))
    assert len(caught) == 1  # once per folder, not per file
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PcdFolder.read(tmp_path / "scan.pcd")


# --- 2. labels ---------------------------------------------------------------------------------------------

def test_unsigned_label_field_with_a_fraction_or_a_negative_value_is_refused_with_its_value(tmp_path):
    path = ascii_pcd(tmp_path / "half.pcd", ["1 2 3 1", "1 2 3 1.5"])
    with pytest.raises(ScanError, match=r"half.pcd' line 12: field 'label' holds 1.5, but its TYPE U SIZE 4 "
                                        r"holds unsigned integers 0 … 4294967295"):
        PcdFolder.read(path)
    path = ascii_pcd(tmp_path / "minus.pcd", ["1 2 3 -2"])
    with pytest.raises(ScanError, match=r"minus.pcd' line 11: field 'label' holds -2, but its TYPE U") as error:
        PcdFolder.read(path)
    assert "4294967294" not in str(error.value)
    # a binary file's uint32 label −2 (as a signed writer stores it): its value read as signed
    write_pcd(tmp_path / "binary.pcd", np.ones((2, 3)), (0, 0, 0, 1, 0, 0, 0),
              labels=np.array([1, -2]).astype(np.uint32))
    with pytest.raises(ScanError, match=r"binary.pcd': field 'label' must hold integers ≥ 0, point 1 has -2 "
                                        r"\(stored as TYPE U SIZE 4: 4294967294\)"):
        PcdFolder.read(tmp_path / "binary.pcd")
    assert PcdFolder.read(ascii_pcd(tmp_path / "ok.pcd", ["1 2 3 7"])).labels.tolist() == [7]


# --- 3. semantic BKI's method file alone --------------------------------------------------------------------

def test_semantic_bki_method_file_alone_says_it_makes_a_two_class_map(tmp_path):
    path = write_config(tmp_path, "semantic_bki.yaml", SBKI_METHOD)
    from tibki.io.config_files import layer_configs

    with pytest.raises(ConfigError) as error:
        layer_configs([path])
    message = str(error.value)
    assert f"'{path}' sets no num_class, so this is a K = 2 map" in message
    assert "free_thresh ≤ occupied_thresh" in message and "got 'free_thresh'" in message
    assert "--config semantic_bki.yaml --config DATASET.yaml" in message and "\n" not in message


# --- 4. tibki eval ------------------------------------------------------------------------------------------

@pytest.fixture
def two_maps(make_map, tmp_path):
    m = make_map(MapConfig(num_class=4, resolution=0.5, ell=1.0))
    m.add_counts(np.array([[2, 0, 0]]), np.array([[0.0, 20.0, 0.0, 0.0]]))
    paths = [tmp_path / "m.npz", tmp_path / "a_rather_long_map_name_of_30.npz"]
    for path in paths:
        m.save(path)
    return paths


def test_eval_reads_a_folder_of_labelled_pcds_writes_null_and_full_map_names(two_maps, tmp_path):
    truth = tmp_path / "truth"
    truth.mkdir()
    ascii_pcd(truth / "scan_1.pcd", ["1.25 0.25 0.25 1"])
    ascii_pcd(truth / "scan_2.pcd", ["1.25 0.25 0.25 2"])
    result = runner.invoke(app, ["eval", *map(str, two_maps), "--truth", str(truth), "-o", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "r.json").read_text()
    out = json.loads(text, parse_constant=lambda name: pytest.fail(f"bare {name} in the JSON"))
    assert out["scans"] == 2 and out["points"] == 2
    assert out["m"]["iou"][1:3] == [0.5, 0.0] and out["m"]["iou"][3] is None and out["m"]["iou"][0] is None
    assert "a_rather_long_map_name_of_30" in result.output and "n/a" in result.output
    header = next(line for line in result.output.splitlines() if line.startswith("class"))
    assert header.split()[-2:] == ["m", "a_rather_long_map_name_of_30"]


def test_eval_truth_folder_that_is_neither_kind_names_what_each_needs(two_maps, tmp_path):
    (tmp_path / "empty").mkdir()
    result = runner.invoke(app, ["eval", str(two_maps[0]), "--truth", str(tmp_path / "empty")])
    assert result.exit_code == 2, result.output
    assert "empty' is neither a SemanticKITTI sequence (velodyne/*.bin" in result.output
    assert "nor a folder of labelled PCD files" in result.output


def test_eval_truth_pcd_with_extra_tokens_warns_as_input_warning(two_maps, tmp_path):
    from tibki.evaluation.files import evaluate_files

    path = ascii_pcd(tmp_path / "extra.pcd", ["1.25 0.25 0.25 1 -1"])
    with pytest.warns(InputWarning, match=r"extra.pcd': 1 of 1 data lines have more values") as caught:
        results = evaluate_files(two_maps[:1], str(path))
    assert len(caught) == 1 and results["m"]["iou"][1] == 1.0
    json.dumps(results, allow_nan=False)


def test_eval_command_prints_the_extra_tokens_warning_as_one_line(two_maps, tmp_path):
    from typer.testing import CliRunner

    from tibki.run.cli import app

    path = ascii_pcd(tmp_path / "extra.pcd", ["1.25 0.25 0.25 1 -1"])
    result = CliRunner().invoke(app, ["eval", str(two_maps[0]), "--truth", str(path)])
    assert result.exit_code == 0, result.output
    assert "warning: " in result.output and "extra.pcd" in result.output and "InputWarning" not in result.output


# --- 6. the README's parameter table ------------------------------------------------------------------------

def _split_outside_parentheses(cell: str) -> list:
    parts, depth, current = [], 0, ""
    for char in cell:
        depth += {"(": 1, ")": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(current.strip())
            current = ""
        else:
            current += char
    return parts + [current.strip()]


def _plain_value(text: str):
    """The value a README cell states ("0.3 (original 0.2)" → 0.3; `auto`, true, none, −1), or a marker
    for a cell that is not a plain value ("origin", "1024 × 1024 × 64 m at …")."""
    text = re.sub(r"\s*\(.*\)$", "", text).strip().replace("−", "-")
    if re.fullmatch(r"`[a-z_]+`", text):
        return text.strip("`")
    if text in ("true", "false"):
        return text == "true"
    if text == "none":
        return None
    if re.fullmatch(r"-?\d+(\.\d+)?", text):
        return float(text)
    return _plain_value


def test_readme_parameter_table_defaults_are_mapconfigs():
    defaults = dataclasses.asdict(MapConfig())
    compared = []
    lines = README.read_text().splitlines()
    start = lines.index("| field | default | meaning |") + 2
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    for line in lines[start:end]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[0].startswith("`"):
            continue
        names = re.findall(r"`([A-Za-z_0-9]+)`", cells[0])
        if not names or not set(names) <= set(defaults):
            continue
        values = _split_outside_parentheses(cells[1])
        assert len(values) == len(names), f"README row {cells[0]}: {len(names)} fields, {len(values)} defaults"
        for name, text in zip(names, values):
            value = _plain_value(text)
            if value is _plain_value:
                continue
            expected = defaults[name]
            assert value == (float(expected) if isinstance(expected, (int, float)) and not isinstance(
                expected, bool) else expected), f"README says {name} = {text!r}, MapConfig() has {expected!r}"
            compared.append(name)
    assert {"resolution", "flow_ell", "flow_sf2", "propagate", "state_rule", "priors"} <= set(compared)
    assert len(compared) >= 25
