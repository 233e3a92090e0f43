"""``make audit``: pip-audit of the installed dependencies against the PyPI advisory data, with the
documented exception list ``.ci/audit-exceptions.txt`` (one advisory id per line, ``# why`` after it;
docs/SECURITY.md). Fails on any other known vulnerability. When the advisory data cannot be reached
(every package skipped, as on an offline or mirrored index) it says so plainly and does not fail:
nothing was checked, and the message must not read as "no vulnerabilities"."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
EXCEPTIONS = HERE / "audit-exceptions.txt"


def exceptions() -> list[str]:
    ids = []
    for line in EXCEPTIONS.read_text().splitlines():
        vuln = line.split("#", 1)[0].strip()
        if vuln:
            ids.append(vuln)
    return ids


def main() -> int:
    exe = Path(sys.executable).with_name("pip-audit")
    cmd = [str(exe), "--local", "--skip-editable", "--progress-spinner", "off", "-f", "json"]
    for vuln in exceptions():
        cmd += ["--ignore-vuln", vuln]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    try:
        report = json.loads(out.stdout)
    except ValueError:
        print(f"make audit: pip-audit failed to run:\n{out.stderr[-2000:]}", file=sys.stderr)
        return 1
    deps = report.get("dependencies", [])
    skipped = [d for d in deps if d.get("skip_reason")]
    vulnerable = [(d["name"], d["version"], v["id"]) for d in deps for v in d.get("vulns", [])]
    if deps and len(skipped) == len(deps):
        print(f"make audit: NOT AUDITED — the advisory data could not be reached for any of the {len(deps)} "
              f"packages ({skipped[0]['skip_reason']}); run `make audit` where pypi.org's JSON API is reachable")
        return 0
    for name, version, vuln in vulnerable:
        print(f"make audit: {name} {version}: {vuln}", file=sys.stderr)
    print(f"make audit: {len(deps) - len(skipped)} packages audited, {len(skipped)} skipped, "
          f"{len(vulnerable)} known vulnerabilities (exceptions: {', '.join(exceptions()) or 'none'})")
    return 1 if vulnerable else 0


if __name__ == "__main__":
    sys.exit(main())
