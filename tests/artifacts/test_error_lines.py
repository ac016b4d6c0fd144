"""Library and OS exceptions become one line about the user's path (``ndp_cli.commands._common.error_line``)."""

import errno
import zipfile

import numpy as np
import pytest
import typer

from ndp_cli.commands._common import error_line, stage_errors, user_path
from ndp_cli.errors import ArtifactError


def test_staging_paths_are_told_as_their_target():
    staged = "/data/runs/.train.ndp-4242.k3j_x.tmp/train/gamma_2/model.npz"
    assert user_path(staged) == "/data/runs/train/gamma_2/model.npz"
    exc = FileExistsError(errno.EEXIST, "File exists", "/data/.out.ndp-7.abc.tmp/out")
    assert error_line(exc) == "/data/out: already exists; remove it or choose another path"
    assert error_line(ArtifactError("torn", path="/d/.x.ndp-1.q.tmp/x/m.json")) == "/d/x/m.json: torn"


@pytest.mark.parametrize(("exc", "line"), [
    (PermissionError(errno.EACCES, "Permission denied", "/data/log.bag"),
     "/data/log.bag: permission denied; check its permissions, or choose another path"),
    (FileNotFoundError(errno.ENOENT, "No such file or directory", "/data/x.toml"),
     "/data/x.toml: no such file or folder; check the path"),
    (IsADirectoryError(errno.EISDIR, "Is a directory", "/data/logs"), "/data/logs: is a folder; expected a file"),
    (OSError(errno.ENOSPC, "No space left on device", "/data/out/flight.parquet"),
     "/data/out/flight.parquet: No space left on device"),
])
def test_os_errors_name_the_path_and_what_to_do(exc, line):
    assert error_line(exc) == line


def test_a_library_error_while_reading_names_the_file(tmp_path):
    """np.load of a damaged .npz raised a bare 'BadZipFile: File is not a zip file'."""
    bad = tmp_path / "model.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(zipfile.BadZipFile) as info:
        dict(np.load(bad))
    line = error_line(info.value)
    assert line.startswith(f"{bad}: unreadable (BadZipFile") and "damaged" in line
    assert error_line(RuntimeError("boom")) == "RuntimeError: boom (run 'ndp --debug ...' for the traceback)"


def test_stage_errors_prints_one_line_and_exits_2(tmp_path, capsys):
    @stage_errors
    def command():
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / ".o.ndp-9.z.tmp" / "o" / "a"))

    with pytest.raises(typer.Exit) as info:
        command()
    assert info.value.exit_code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"ERROR: {tmp_path / 'o' / 'a'}: permission denied; check its permissions, or choose another path"]
