# ruff: noqa: E501 - the mutants are source snippets, kept on one line each
"""Hand-made mutants of issue 33's storage and request-handling code; each must be killed.

    python tools/mutants_storage.py          # every mutant (a few minutes once the kernels are cached)
    python tools/mutants_storage.py 3 9      # some, by index

Each mutant is one textual edit of a copy of ``src/`` (in the temporary folder; the working tree is
never modified); its targeted tests run against the copy (``PYTHONPATH``) and must fail.
Results: benchmarks/results/mutation.md ("Issue 33").
"""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = str(ROOT / "src")
DST = os.path.join(tempfile.gettempdir(), "dcgame-mutants-storage", "src")
T = str(ROOT / "tests") + "/"
MUTANTS = [
    (
        "digest not compared",
        "dcgame/experiment/runner.py",
        'if table_digest(frame) != meta_r["digest"].get(kind):',
        "if False:",
        [T + "test_campaign.py", "-k", "changed_value or bit_flip"],
    ),
    (
        "row count not compared",
        "dcgame/experiment/runner.py",
        'if len(frame) != meta_r["rows"].get(kind):',
        "if False:",
        [T + "test_campaign.py", "-k", "dropped"],
    ),
    (
        "reused chunks not verified up front",
        "dcgame/experiment/runner.py",
        "reused = {i: _load_chunk(chunk_dir, by_index[i], fingerprint, sweep) for i in sorted(finished)}",
        "reused = {i: SweepResult(*_read_parquet(_chunk_paths(chunk_dir, by_index[i])[0])[:1], _read_parquet(_chunk_paths(chunk_dir, by_index[i])[1])[0]) for i in sorted(finished)}",
        [T + "test_campaign.py", "-k", "changed_value or dropped or bit_flip"],
    ),
    (
        "NaN not canonicalised",
        "dcgame/experiment/runner.py",
        "values = np.where(np.isnan(values), np.array(np.nan, dtype=dtype), values)",
        "values = values",
        [T + "test_campaign.py", "-k", "digest or in_memory or leftover"],
    ),
    (
        "clean-up without the rename",
        "dcgame/preflight.py",
        "        os.replace(path, trash)\n",
        "        trash = path\n",
        [T + "test_storage_faults.py", "-k", "without_a_manifest"],
    ),
    (
        "leftover temporaries kept",
        "dcgame/preflight.py",
        '        elif entry.startswith(".") and path.is_file():\n            path.unlink()',
        '        elif entry.startswith(".") and path.is_file():\n            pass',
        [T + "test_storage_faults.py", "-k", "temporary_files"],
    ),
    (
        "empty error log kept",
        "dcgame/preflight.py",
        "path.stat().st_size == 0:\n            path.unlink()",
        "path.stat().st_size == 0:\n            pass",
        [T + "test_storage_faults.py", "-k", "temporary_files"],
    ),
    (
        "complete run not recognised",
        "dcgame/preflight.py",
        'if stored.get("run_fingerprint") == run_id and not overwrite:',
        "if False:",
        [T + "test_storage_faults.py", "-k", "complete"],
    ),
    (
        "foreign folder accepted",
        "dcgame/preflight.py",
        "    if foreign and not overwrite:",
        "    if False:",
        [T + "test_storage_faults.py", "-k", "foreign or other_parts"],
    ),
    (
        "overwrite keeps old files",
        "dcgame/preflight.py",
        "                    (folder / name).unlink()",
        "                    pass",
        [T + "test_storage_faults.py", "-k", "different_finished"],
    ),
    (
        "env errno list ignored",
        "dcgame/preflight.py",
        "    if exc.errno not in ENVIRONMENT_ERRNOS:\n        return None",
        "    return None",
        [T + "test_storage_faults.py", "-k", "environment_failure"],
    ),
    (
        "error log left when write fails",
        "dcgame/preflight.py",
        "        with contextlib.suppress(OSError):\n            path.unlink()\n        return None",
        "        return None",
        [T + "test_storage_faults.py", "-k", "cannot_be_written"],
    ),
    (
        "log folder check raises",
        "dcgame/preflight.py",
        "    except (OSError, TypeError, ValueError):\n        pass\n    return Path(tempfile.gettempdir())",
        "    except TypeError:\n        pass\n    return Path(tempfile.gettempdir())",
        [T + "test_storage_faults.py", "-k", "too_long"],
    ),
    (
        "content type not checked",
        "dcgame/explore/server.py",
        '        if kind != "application/json":',
        "        if False:",
        [T + "test_explore_server.py", "-k", "cross_origin"],
    ),
    (
        "origin not checked",
        "dcgame/explore/server.py",
        '            if parts.scheme != "http" or parts.netloc != host:',
        "            if False:",
        [T + "test_explore_server.py", "-k", "cross_origin"],
    ),
    (
        "host allow-list off when not loopback",
        "dcgame/explore/server.py",
        "        name = self._host_name()\n        if name in self.server.allowed_hosts:\n            return",
        "        name = self._host_name()\n        if name in self.server.allowed_hosts or not self.server.loopback:\n            return",
        [T + "test_explore_server.py", "-k", "allow_list"],
    ),
    (
        "disconnect never seen",
        "dcgame/explore/server.py",
        '            return bool(readable) and self.connection.recv(1, socket.MSG_PEEK) == b""',
        "            return False",
        [T + "test_explore_server.py", "-k", "disconnected"],
    ),
    (
        "Content-Length not validated",
        "dcgame/explore/server.py",
        "        if not text.isdigit():",
        "        if False:",
        [T + "test_explore_server.py", "-k", "malformed"],
    ),
    (
        "no connection cap",
        "dcgame/explore/server.py",
        "        if not self.connections.acquire(blocking=False):",
        "        if False:",
        [T + "test_explore_server.py", "-k", "beyond_the_cap"],
    ),
    (
        "resets traced",
        "dcgame/explore/server.py",
        "        if isinstance(exc, ConnectionError | TimeoutError):\n            return",
        "        if False:\n            return",
        [T + "test_explore_server.py", "-k", "malformed"],
    ),
    (
        "run cache unbounded in bytes",
        "dcgame/explore/compute.py",
        "                self.bytes > self.max_bytes and len(self._store) > 1\n            ):\n                old, _ = self._store.popitem(last=False)\n                self.bytes -= self._sizes.pop(old)\n            pending",
        "                False\n            ):\n                old, _ = self._store.popitem(last=False)\n                self.bytes -= self._sizes.pop(old)\n            pending",
        [T + "test_explore_server.py", "-k", "byte_bounds"],
    ),
    (
        "view cache unbounded in bytes",
        "dcgame/explore/compute.py",
        "                self.bytes > self.max_bytes and len(self._store) > 1\n            ):\n                old, _ = self._store.popitem(last=False)\n                self.bytes -= self._sizes.pop(old)\n\n",
        "                False\n            ):\n                old, _ = self._store.popitem(last=False)\n                self.bytes -= self._sizes.pop(old)\n\n",
        [T + "test_explore_server.py", "-k", "byte_bounds"],
    ),
    (
        "IPv6 family not chosen",
        "dcgame/explore/server.py",
        "    if family == socket.AF_INET6:",
        "    if False:",
        [T + "test_explore_server.py", "-k", "ipv6"],
    ),
    (
        "name pattern by match",
        "dcgame/experiment/toml.py",
        "    if not NAME_PATTERN.fullmatch(name):",
        "    if not re.match(NAME_PATTERN.pattern + '$', name):",
        [T + "test_hostile.py", "-k", "name-"],
    ),
    (
        "no depth check",
        "dcgame/experiment/toml.py",
        "        if depth > MAX_DEPTH:",
        "        if False:",
        [T + "test_hostile.py", "-k", "nesting"],
    ),
]
only = sys.argv[1:]
# One copy of the sources, refreshed (mtimes kept, so numba's caches beside it stay valid).
shutil.copytree(SRC, DST, ignore=shutil.ignore_patterns("__pycache__"), dirs_exist_ok=True)
results = []
for i, (what, path, old, new, tests) in enumerate(MUTANTS):
    if only and str(i) not in only:
        continue
    for name in {m[1] for m in MUTANTS}:  # every mutated file back to the original (mtime kept)
        shutil.copy2(f"{SRC}/{name}", f"{DST}/{name}")
    text = open(f"{DST}/{path}").read()
    assert text.count(old) == 1, (what, text.count(old))
    open(f"{DST}/{path}", "w").write(text.replace(old, new))
    env = dict(os.environ, PYTHONPATH=DST)
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        cwd=str(ROOT),
    )
    verdict = "killed" if r.returncode != 0 else "SURVIVED"
    results.append((i, what, verdict))
    print(i, what, verdict, r.stdout.strip().splitlines()[-1] if r.stdout.strip() else "", flush=True)
print(sum(v == "killed" for *_, v in results), "of", len(results), "killed")
