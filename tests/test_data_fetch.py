"""`jbc data fetch` against a local HTTP server on the loopback address (no network), and `jbc.data.path`."""

from __future__ import annotations

import hashlib
import http.server
import threading
from types import SimpleNamespace

import pytest

from jbc import data
from jbc.cli import main
from jbc.sims.energyplus import Idf

# a 9.5 model of classes the upgrade knows, so that fetch's upgrade runs on it
TINY_IDF = b"Version,9.5;\n\nTimestep,20;\n"
PUBLISHED = {  # name in the data folder: (path on the server, content)
    "w.epw": ("simulation/energyplus/x/wf/w.epw", b"LOCATION,Somewhere\n"),
    "model.idf": ("simulation/energyplus/x/src/model.idf", TINY_IDF),
    "LICENSE.txt": ("LICENSE.txt", b"BSD 3-Clause License\n"),
}


@pytest.fixture
def server(tmp_path, monkeypatch):
    """A folder served over HTTP on 127.0.0.1; ``requests`` lists the paths asked for."""
    for var in ("no_proxy", "NO_PROXY"):
        monkeypatch.setenv(var, "127.0.0.1")
    root = tmp_path / "served"
    root.mkdir()
    asked: list[str] = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(root), **kwargs)

        def do_GET(self):
            asked.append(self.path)
            super().do_GET()

        def log_message(self, *args):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    yield SimpleNamespace(root=root, url=f"http://127.0.0.1:{httpd.server_address[1]}/", requests=asked)
    httpd.shutdown()
    httpd.server_close()
    thread.join()


def _publish(root) -> dict[str, data.Source]:
    """Serve `PUBLISHED` under ``root``; the registry of its files with their SHA-256."""
    registry = {}
    for name, (where, content) in PUBLISHED.items():
        (root / where).parent.mkdir(parents=True, exist_ok=True)
        (root / where).write_bytes(content)
        registry[name] = data.Source(where, hashlib.sha256(content).hexdigest())
    return registry


def test_fetch_downloads_checks_and_upgrades_once(server, tmp_path, monkeypatch):
    registry = _publish(server.root)
    dest = tmp_path / "cache"
    paths = data.fetch(dest, base_url=server.url, files=registry)
    assert [p.relative_to(dest).as_posix() for p in paths] == ["w.epw", "model.idf", "LICENSE.txt",
                                                               "v25/model_v25.idf"]
    assert all((dest / name).read_bytes() == content for name, (_, content) in PUBLISHED.items())
    assert Idf.read(dest / "v25" / "model_v25.idf").version == "25.2"
    assert (dest / "v25" / "model_v25.interface.json").is_file()
    assert sorted(server.requests) == sorted("/" + where for where, _ in PUBLISHED.values())
    # a second fetch downloads nothing and keeps the upgrade
    upgraded_at = (dest / "v25" / "model_v25.idf").stat().st_mtime_ns
    assert data.fetch(dest, base_url=server.url, files=registry) == paths
    assert len(server.requests) == len(PUBLISHED)
    assert (dest / "v25" / "model_v25.idf").stat().st_mtime_ns == upgraded_at
    # JBC_DATA points jbc at that folder
    monkeypatch.setenv(data.ENV, str(dest))
    assert data.data_dir() == dest
    assert data.path("w.epw") == dest / "w.epw" and data.path(data.upgraded_name("model.idf")) == paths[-1]


def test_corrupted_download_is_refused_by_its_hash(server, tmp_path):
    registry = _publish(server.root)
    (server.root / PUBLISHED["model.idf"][0]).write_bytes(TINY_IDF + b"! tampered\n")
    dest = tmp_path / "cache"
    with pytest.raises(ValueError, match=r"^model\.idf: refused, SHA256 hash of downloaded file .*model\.idf\) "
                                         r"does not match the known hash"):
        data.fetch(dest, base_url=server.url, files=registry)
    assert not (dest / "model.idf").exists() and not (dest / "v25").exists()
    assert (dest / "w.epw").is_file()  # the files before it are kept, checked


def test_corrupted_cached_file_is_downloaded_again(server, tmp_path):
    registry = _publish(server.root)
    dest = tmp_path / "cache"
    data.fetch(dest, base_url=server.url, files=registry)
    (dest / "w.epw").write_bytes(b"LOCATION,Elsewhere\n")
    data.fetch(dest, base_url=server.url, files=registry)
    assert (dest / "w.epw").read_bytes() == PUBLISHED["w.epw"][1]
    assert server.requests.count("/" + PUBLISHED["w.epw"][0]) == 2 and len(server.requests) == len(PUBLISHED) + 1


def test_a_file_missing_on_the_server_names_it(server, tmp_path):
    registry = _publish(server.root)
    (server.root / PUBLISHED["w.epw"][0]).unlink()
    with pytest.raises(OSError, match=r"^w\.epw: download from http://127\.0\.0\.1:\d+/simulation/energyplus/x/wf/"
                                      r"w\.epw failed \(404 .*point JBC_DATA at a copy"):
        data.fetch(tmp_path / "cache", base_url=server.url, files=registry)


def test_cli_fetch(server, tmp_path, monkeypatch, capsys):
    import jbc.sims.energyplus

    monkeypatch.setattr(data, "ENERGYM_FILES", _publish(server.root))
    monkeypatch.setattr(jbc.sims.energyplus, "energyplus_available", lambda: False)
    monkeypatch.setenv(data.ENV, str(tmp_path / "elsewhere"))
    dest = tmp_path / "cache"
    assert main(["data", "fetch", "--dir", str(dest), "--url", server.url]) == 0
    out = capsys.readouterr().out
    assert f"{dest}: 4 files, Energym (bsl546/energym at {data.ENERGYM_COMMIT[:12]}" in out
    assert "  v25/model_v25.idf" in out and "  LICENSE.txt" in out
    assert f"jbc reads {tmp_path / 'elsewhere'} (JBC_DATA is set): set JBC_DATA={dest} to use these files" in out
    assert "note: EnergyPlus is not installed; the v25/ models are ready for it" in out
    (server.root / PUBLISHED["LICENSE.txt"][0]).write_bytes(b"other terms\n")
    (dest / "LICENSE.txt").unlink()
    assert main(["data", "fetch", "--dir", str(dest), "--url", server.url]) == 2
    assert capsys.readouterr().err.startswith("jbc data: error: LICENSE.txt: refused, SHA256 hash of downloaded")


def test_missing_file_says_to_fetch(tmp_path, monkeypatch):
    monkeypatch.setenv(data.ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match=rf"^ESP_Barcelona\.081810_IWEC\.epw: no such file in {tmp_path} "
                                                rf"\(JBC_DATA={tmp_path}\); run `jbc data fetch`"):
        data.path("ESP_Barcelona.081810_IWEC.epw")
    with pytest.raises(FileNotFoundError, match=r"v25/Apartments_heavy_th_v25\.idf: .*run `jbc data fetch`"):
        data.path("v25/Apartments_heavy_th_v25.idf")
    # a file that fetch does not provide says so
    with pytest.raises(FileNotFoundError, match=r"traces/x\.npz: .*`jbc data fetch` downloads the Energym files "
                                                r"\(.*\), not this one: set JBC_DATA to a folder that holds it"):
        data.path("traces/x.npz")
    for bad in ("../x.epw", "/x.epw", ""):
        with pytest.raises(ValueError, match="data file name: expected a path relative to the data folder"):
            data.path(bad)
    # without JBC_DATA: the user cache
    monkeypatch.delenv(data.ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert data.data_dir() == data.cache_dir() == tmp_path / "xdg" / "jbc" / "energym"
    with pytest.raises(FileNotFoundError, match=r"no such file in .*xdg/jbc/energym \(jbc's data cache\); run `jbc"):
        data.path("LICENSE.txt")


def test_pinned_hashes_are_those_of_the_reference_copy(energym_dir):
    for name, source in data.ENERGYM_FILES.items():
        assert hashlib.sha256((energym_dir / name).read_bytes()).hexdigest() == source.sha256, name
        assert source.path.rsplit("/", 1)[-1] == name
    assert data.ENERGYM_URL == f"https://raw.githubusercontent.com/bsl546/energym/{data.ENERGYM_COMMIT}/"
