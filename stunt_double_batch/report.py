"""Per-job JSON records, the summary CSV and the self-contained HTML page."""
from __future__ import annotations

import base64
import csv
import html
import json
import os
from pathlib import Path

COLUMNS = ["job", "kind", "status", "input", "armatures", "frames", "mean_error_mm", "max_error_mm",
           "foot_penetration_mm", "glitches", "wall_time_s", "cpu_time_s", "attempts", "worker", "content_hash",
           "output", "message"]


def record_path(out: Path, job_id: str) -> Path:
    return Path(out) / "jobs" / job_id / "record.json"


def read_record(out: Path, job_id: str) -> dict | None:
    try:
        return json.loads(record_path(out, job_id).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def write_record(out: Path, record: dict) -> Path:
    path = record_path(out, record["job"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)
    return path


def figures(record: dict) -> dict:
    """Tracking figures over the job's armatures (worst case for max, mean of means)."""
    runs = record.get("armatures") or []
    if not runs:
        return {}
    return {
        "armatures": " ".join(r["armature"] for r in runs),
        "frames": " ".join(f"{r['frame_start']}-{r['frame_end']}" for r in runs),
        "mean_error_mm": round(sum(r["mean_error_mm"] for r in runs) / len(runs), 3),
        "max_error_mm": round(max(r["max_error_mm"] for r in runs), 3),
        "foot_penetration_mm": round(max(r["foot_penetration_mm"] for r in runs), 3),
        "glitches": sum(len(r.get("meta", {}).get("glitch_frames", [])) for r in runs),
    }


def row(record: dict, status: str | None = None) -> dict:
    out = record.get("outputs", {})
    return {
        "job": record["job"], "kind": record["kind"], "status": status or record["status"], "input": record["input"],
        **dict.fromkeys(("armatures", "frames", "mean_error_mm", "max_error_mm", "foot_penetration_mm",
                         "glitches"), ""),
        **figures(record),
        "wall_time_s": round(record.get("wall_time_s", 0.0), 2), "cpu_time_s": round(record.get("cpu_time_s", 0.0), 2),
        "attempts": record.get("attempts", 0),
        "worker": record.get("worker") or "", "content_hash": record.get("content_hash", "")[:16],
        "output": out.get("clip") or out.get("blend") or "", "message": record.get("message", ""),
    }


def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def _img(path: str) -> str:
    try:
        data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    except OSError:
        return ""
    return f'<img src="data:image/png;base64,{data}" alt="contact sheet">'


def write_html(path: Path, rows: list[dict], records: dict[str, dict], title: str, totals: str) -> None:
    """One page, images inlined, so it can be mailed or archived on its own."""
    e = html.escape
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>", f"<title>{e(title)}</title>",
        ("<style>body{font:14px sans-serif;margin:1.5em}table{border-collapse:collapse}"
         "td,th{border:1px solid #ccc;padding:4px 8px;vertical-align:top;text-align:left}"
         ".ok{color:#070}.failed{color:#b00;font-weight:bold}.skipped{color:#666}"
         "img{max-width:480px;display:block}</style></head><body>"),
        f"<h1>{e(title)}</h1><p>{e(totals)}</p><table><tr>",
        "".join(f"<th>{e(c)}</th>" for c in ("job", "status", "tracking", "contact sheet", "details")), "</tr>",
    ]
    for r in rows:
        rec = records.get(r["job"], {})
        tracking = (f"mean {r['mean_error_mm']} mm<br>max {r['max_error_mm']} mm<br>glitches {r['glitches']}"
                    if r["mean_error_mm"] != "" else "")
        sheets = "".join(_img(p) for p in rec.get("outputs", {}).get("previews", []))
        details = (f"{e(r['kind'])}: {e(r['input'])}<br>frames {e(str(r['frames']))}<br>"
                   f"{e(str(r['wall_time_s']))} s, attempts {e(str(r['attempts']))}<br>"
                   f"output {e(r['output'])}" + (f"<br><b>{e(r['message'])}</b>" if r["message"] else ""))
        parts.append(f"<tr><td>{e(r['job'])}</td><td class='{e(r['status'])}'>{e(r['status'])}</td>"
                     f"<td>{tracking}</td><td>{sheets}</td><td>{details}</td></tr>")
    parts.append("</table></body></html>")
    Path(path).write_text("".join(parts), encoding="utf-8")
