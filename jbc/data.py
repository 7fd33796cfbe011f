"""The paper's building and weather files: where jbc finds them, and `fetch` to download them.

They are the Energym "Apartments" EnergyPlus model (9.5 input, the ``th`` and
``pump`` variants) and its two Barcelona weather files, taken from the
Energym repository (BSD-3; its licence is kept beside them as
``LICENSE.txt``) at one pinned commit and checked against their SHA-256.
`fetch` also writes each model upgraded to EnergyPlus 25.2 input, once, in
``v25/``.

`path` reads ``$JBC_DATA`` when it is set (a folder laid out as `fetch`
lays out its downloads: the files at its top, ``v25/`` beside them), else
the user cache that `fetch` fills (`cache_dir`). It never downloads: a
missing file raises `FileNotFoundError` that says to run ``jbc data fetch``.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath
from typing import NamedTuple

import pooch

__all__ = [
    "ENERGYM_COMMIT", "ENERGYM_FILES", "ENERGYM_REPOSITORY", "ENERGYM_URL", "ENV", "Source", "cache_dir", "data_dir",
    "fetch", "path", "upgraded_name",
]

#: The environment variable naming a folder that holds the files (then `path` reads only there).
ENV = "JBC_DATA"

ENERGYM_REPOSITORY = "bsl546/energym"
#: The Energym commit the files are pinned at; `ENERGYM_FILES` holds their SHA-256.
ENERGYM_COMMIT = "6a7ac587540e58970f3588ee066faf9ffdc7fb8b"
ENERGYM_URL = f"https://raw.githubusercontent.com/{ENERGYM_REPOSITORY}/{ENERGYM_COMMIT}/"


class Source(NamedTuple):
    """Where a data file comes from: its path in the repository, and its SHA-256 (hex)."""

    path: str
    sha256: str


_APARTMENTS = "simulation/energyplus/apartments"

#: ``{name: Source}``: the files `fetch` downloads, by their name in the data folder.
ENERGYM_FILES: dict[str, Source] = {
    "Apartments_heavy_th.idf": Source(
        f"{_APARTMENTS}/src/Apartments_heavy_th.idf",
        "d8c4cd7ce5142684ecf5c5a23eb45536cf2f55ad336ca82b63b1f6f9a0c160ea"),
    "Apartments_heavy_pump.idf": Source(
        f"{_APARTMENTS}/src/Apartments_heavy_pump.idf",
        "24e56e9ded6f3713cfce0edd7e5f3f773866bd80cc80d4ce22357204074c0545"),
    "ESP_Barcelona.081810_IWEC.epw": Source(
        f"{_APARTMENTS}/wf/ESP_Barcelona.081810_IWEC.epw",
        "3989bb42266aca7e5a311c435b06dd7958704cfe21fce3dfe693df756332e409"),
    "ESP_CT_Barcelona-El.Prat.AP.081810_TMYx.epw": Source(
        f"{_APARTMENTS}/wf/ESP_CT_Barcelona-El.Prat.AP.081810_TMYx.epw",
        "3d73008a5d73d68eff89454900fa5d0b01262a0837efe1aff05e652b6c3bbc4b"),
    "LICENSE.txt": Source(
        "LICENSE.txt",
        "a897ed7748368ab645df26d2505d932ba57cc458d561f7dbcb8025256f492589"),
}


def cache_dir() -> Path:
    """Where `fetch` downloads by default: ``energym/`` in jbc's user cache directory."""
    return Path(pooch.os_cache("jbc")) / "energym"


def data_dir() -> Path:
    """The folder `path` reads: ``$JBC_DATA`` when it is set, else `cache_dir`."""
    env = os.environ.get(ENV)
    return Path(env).expanduser() if env else cache_dir()


def upgraded_name(name: str) -> str:
    """``v25/<stem>_v25.idf``: where `fetch` writes the EnergyPlus 25.2 input of the 9.5 model ``name``."""
    return f"v25/{PurePosixPath(name).stem}_v25.idf"


def path(name: str) -> Path:
    """The data file ``name`` (e.g. ``"ESP_Barcelona.081810_IWEC.epw"``, ``"v25/Apartments_heavy_th_v25.idf"``).

    Raises:
        FileNotFoundError: it is not in `data_dir`; the message says to run ``jbc data fetch``
            (or, for a file that `fetch` does not provide, to point ``JBC_DATA`` at a copy).
        ValueError: ``name`` is not a relative path inside the data folder.
    """
    rel = PurePosixPath(name)
    if not rel.parts or rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"data file name: expected a path relative to the data folder, got {name!r}")
    folder = data_dir()
    found = folder.joinpath(*rel.parts)
    if found.is_file():
        return found
    where = f"{ENV}={os.environ[ENV]}" if os.environ.get(ENV) else "jbc's data cache"
    fetched = set(ENERGYM_FILES) | {upgraded_name(n) for n in ENERGYM_FILES if n.endswith(".idf")}
    if rel.as_posix() in fetched:
        hint = (f"run `jbc data fetch` to download the paper's building and weather files"
                + (f" (then unset {ENV}, or point it at the downloaded folder)" if os.environ.get(ENV) else ""))
    else:
        hint = (f"`jbc data fetch` downloads the Energym files ({', '.join(sorted(fetched))}), not this one: "
                f"set {ENV} to a folder that holds it")
    raise FileNotFoundError(f"{name}: no such file in {folder} ({where}); {hint}")


def fetch(dest: str | os.PathLike | None = None, *, base_url: str = ENERGYM_URL,
          files: dict[str, Source] | None = None, progress: bool = False) -> list[Path]:
    """Download the data files into ``dest``, check each SHA-256, and upgrade the 9.5 models once.

    A file already in ``dest`` with its hash is kept (nothing is downloaded
    twice); one with another hash is downloaded again. Each ``*.idf`` is then
    upgraded to EnergyPlus 25.2 input (`jbc.sims.energyplus.upgrade_file`) as
    `upgraded_name` with its ``.interface.json``, unless both are there. The
    upgrade is text editing: it needs no EnergyPlus.

    Args:
        dest: the folder (made absolute), created if absent; default `cache_dir`.
        base_url: the repository's raw files at the pinned commit (`ENERGYM_URL`);
            a mirror with the same layout serves as well.
        files: ``{name: Source}``; default `ENERGYM_FILES`.
        progress: show a progress bar per download.

    Returns:
        The paths of the files, in ``files`` order, then those of the upgraded models.

    Raises:
        ValueError: a downloaded file does not match its SHA-256 (the message names
            it; the download is not kept).
        OSError: a download failed (no network, no such file on the server).
    """
    import requests  # pooch's HTTP client

    from jbc.sims.energyplus.upgrade import upgrade_file

    dest = Path(os.path.abspath(Path(dest).expanduser())) if dest is not None else cache_dir()
    files = ENERGYM_FILES if files is None else files
    base = base_url if base_url.endswith("/") else base_url + "/"
    store = pooch.create(path=dest, base_url=base, registry={n: f"sha256:{s.sha256}" for n, s in files.items()},
                         urls={n: base + s.path for n, s in files.items()})
    downloader = pooch.HTTPDownloader(progressbar=progress)
    paths = []
    for name in files:
        try:
            paths.append(Path(store.fetch(name, downloader=downloader)))
        except ValueError as err:  # pooch: the hash does not match
            raise ValueError(f"{name}: refused, {err}") from None
        except requests.RequestException as err:
            raise OSError(f"{name}: download from {store.get_url(name)} failed ({err}); without a network, "
                          f"point {ENV} at a copy of the files") from err
    for name in (n for n in files if n.endswith(".idf")):
        dst = dest / upgraded_name(name)
        if not (dst.is_file() and dst.with_name(f"{dst.stem}.interface.json").is_file()):
            dst.parent.mkdir(parents=True, exist_ok=True)
            upgrade_file(dest / name, dst)
        paths.append(dst)
    return paths
