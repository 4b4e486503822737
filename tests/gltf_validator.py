"""Run the Khronos glTF-Validator (npm package ``gltf-validator``) on GLB/glTF bytes.

The package lives in ``tests/.node`` (git-ignored); install it with
``npm install --prefix tests/.node gltf-validator`` (the Makefile does).  Tests call
:func:`validate` and skip, with that instruction, when node or the package is missing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

NODE_DIR = Path(__file__).resolve().parent / ".node"
PACKAGE = NODE_DIR / "node_modules" / "gltf-validator"

_SCRIPT = r"""
const validator = require(process.argv[1]);
const chunks = [];
process.stdin.on('data', (c) => chunks.push(c));
process.stdin.on('end', () => {
  const data = new Uint8Array(Buffer.concat(chunks));
  validator.validateBytes(data, { maxIssues: 200 })
    .then((report) => { process.stdout.write(JSON.stringify(report)); })
    .catch((err) => { process.stderr.write(String(err)); process.exit(3); });
});
"""


def missing_reason() -> str | None:
    """Why the validator cannot run here (a sentence), or None when it can."""
    if shutil.which("node") is None:
        return "node is not installed; install Node.js to run the glTF-Validator tests"
    if not (PACKAGE / "package.json").exists():
        return f"gltf-validator is not installed; run: npm install --prefix {NODE_DIR} gltf-validator"
    return None


def validate(data: bytes, timeout: float = 120.0) -> dict:
    """The validator's report (dict) for GLB or glTF bytes; skips the calling test if unavailable.

    ``report["issues"]["numErrors"]`` counts errors; ``report["issues"]["messages"]`` lists them.
    """
    reason = missing_reason()
    if reason:
        pytest.skip(reason)
    result = subprocess.run(["node", "-e", _SCRIPT, str(PACKAGE)], input=data, capture_output=True,
                            timeout=timeout, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"gltf-validator failed: {result.stderr.decode(errors='replace')[:500]}")
    return json.loads(result.stdout)


def errors(report: dict) -> list[str]:
    """One line per error message of a report (code: message @ pointer)."""
    return [f"{m.get('code')}: {m.get('message')} @ {m.get('pointer', '')}"
            for m in report.get("issues", {}).get("messages", []) if m.get("severity") == 0]
