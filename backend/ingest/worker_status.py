"""Serve's ``/metrics`` and ``/readyz`` over all its ingest workers (``serve --ingest-workers N``).

Each child worker serves its own status on a loopback port (``adhesion ingest --status-port``,
:mod:`backend.ingest.status_server`); serve asks them when it is asked itself. The metrics of all
workers are one Prometheus exposition, each sample labelled with its ``worker``; the families stay
grouped (the text format wants every line of a metric family together), and
``adhesion_ingest_worker_up`` says which children answered. Readiness is degraded while any
worker is (a child being restarted included), with that worker's reasons.
"""

from __future__ import annotations

import json
import re
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor

ASK_TIMEOUT_S = 1.0  # a child that does not answer within this is reported down (a scrape must stay quick)

_SAMPLE_NAME = re.compile(r"^([A-Za-z_:][A-Za-z0-9_:]*)(\{?)")


def labelled(text: str, worker: str) -> list[tuple[str, list[str], list[str]]]:
    """The exposition ``text`` as (family, comment lines, sample lines), each sample with ``worker``."""
    families: list[tuple[str, list[str], list[str]]] = []
    current: tuple[str, list[str], list[str]] | None = None
    label = f'worker="{_escape(worker)}"'
    for line in text.splitlines():
        if not line.strip():
            continue
        if line.startswith("#"):
            parts = line.split(maxsplit=3)
            if len(parts) >= 3 and parts[1] in ("HELP", "TYPE"):
                if current is None or current[0] != parts[2]:
                    current = (parts[2], [], [])
                    families.append(current)
                current[1].append(line)
            continue
        match = _SAMPLE_NAME.match(line)
        if match is None:
            continue  # not a sample line: nothing Prometheus would read either
        name, brace = match.group(1), match.group(2)
        if current is None or not name.startswith(current[0]):
            current = (name, [], [])
            families.append(current)
        rest = line[match.end():]
        if brace:
            current[2].append(f"{name}{{{label}{',' if not rest.startswith('}') else ''}{rest}")
        else:
            current[2].append(f"{name}{{{label}}}{rest}")
    return families


def merged_metrics(texts: Mapping[str, str]) -> str:
    """One exposition of several workers' ``texts`` (worker id → its /metrics), grouped by family."""
    order: list[str] = []
    comments: dict[str, list[str]] = {}
    samples: dict[str, list[str]] = {}
    for worker, text in texts.items():
        for family, family_comments, family_samples in labelled(text, worker):
            if family not in samples:
                order.append(family)
                comments[family], samples[family] = family_comments, []
            samples[family].extend(family_samples)
    lines = [line for family in order for line in (*comments[family], *samples[family])]
    return "\n".join(lines) + "\n"


class WorkerStatus:
    """Serve's view of its ingest workers' status: its own in-process worker and the children's ports."""

    def __init__(self, own_worker: str, own_metrics: Callable[[], str], children: Callable[[], Mapping[str, str]]) -> None:
        self._own_worker = own_worker
        self._own_metrics = own_metrics
        self._children = children  # worker id -> status base URL (http://127.0.0.1:PORT)
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="worker-status")

    def metrics(self) -> str:
        """Every worker's ingest metrics, labelled, and which children answered."""
        children = dict(self._children())
        answers = dict(zip(children, self._pool.map(lambda url: _get(f"{url}/metrics"), children.values())))
        texts = {self._own_worker: self._own_metrics()}
        texts.update({worker: body for worker, (status, body) in answers.items() if status == 200})
        up = ["# HELP adhesion_ingest_worker_up Whether a child ingest worker answered its status port (1) or not (0).",
              "# TYPE adhesion_ingest_worker_up gauge"]
        up += [f'adhesion_ingest_worker_up{{worker="{_escape(worker)}"}} {int(status == 200)}' for worker, (status, _) in answers.items()]
        return merged_metrics(texts) + "\n".join(up) + "\n"

    def problems(self) -> list[str]:
        """Why a child worker is not ready (its own reasons, or that it does not answer)."""
        children = dict(self._children())
        out = []
        for worker, (status, body) in zip(children, self._pool.map(lambda url: _get(f"{url}/readyz"), children.values())):
            if status is None:
                out.append(f"ingest worker {worker}: not answering ({body})")
                continue
            try:
                reasons = list(json.loads(body).get("reasons", []))
            except (ValueError, AttributeError):
                reasons = [f"unreadable /readyz answer (HTTP {status})"]
            if status != 200 and not reasons:
                reasons = [f"/readyz answered HTTP {status}"]
            out.extend(f"ingest worker {worker}: {reason}" for reason in reasons)
        return out

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


def _get(url: str) -> tuple[int | None, str]:
    """(HTTP status, body); (None, why) when there is no answer."""
    try:
        with urllib.request.urlopen(url, timeout=ASK_TIMEOUT_S) as response:  # noqa: S310 (loopback, our own children)
            return response.status, response.read().decode("utf-8", errors="replace")
    except urllib.error.HTTPError as error:
        return error.code, error.read().decode("utf-8", errors="replace")
    except (OSError, ValueError) as error:
        return None, type(error).__name__ if not str(error) else str(error)[:120]


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
