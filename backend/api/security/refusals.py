"""Counters of what the API refused and of its faults, for ``/metrics`` (every reason, even at 0)."""

from __future__ import annotations

import threading
from collections import Counter
from enum import StrEnum


class Refusal(StrEnum):
    """Why a request was refused (the ``reason`` label of ``adhesion_api_refused_total``)."""

    MISSING_TOKEN = "missing_token"  # 401
    INVALID_TOKEN = "invalid_token"  # 401: not a token of this service
    REVOKED_TOKEN = "revoked_token"  # 401
    EXPIRED_TOKEN = "expired_token"  # 401
    INSUFFICIENT_SCOPE = "insufficient_scope"  # 403: e.g. a read token on an admin route
    REMOTE_CHANGE_IN_OPEN_MODE = "remote_change_in_open_mode"  # 403: open mode takes changes from localhost only
    BODY_TOO_LARGE = "body_too_large"  # 413
    RATE_LIMITED = "rate_limited"  # 429


class ApiMetrics:
    """Thread-safe counters: refusals by reason, responses by status class, database faults."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.refused: Counter[Refusal] = Counter()
        self.responses: Counter[str] = Counter()
        self.database_errors = 0

    def refuse(self, reason: Refusal) -> None:
        with self._lock:
            self.refused[reason] += 1

    def response(self, status: int) -> None:
        with self._lock:
            self.responses[f"{status // 100}xx"] += 1

    def database_error(self) -> None:
        with self._lock:
            self.database_errors += 1

    def prometheus(self) -> str:
        with self._lock:
            lines = [
                "# HELP adhesion_api_refused_total API requests refused, by reason.",
                "# TYPE adhesion_api_refused_total counter",
                *(f'adhesion_api_refused_total{{reason="{r.value}"}} {self.refused[r]}' for r in Refusal),
                "# HELP adhesion_api_responses_total API responses by status class.",
                "# TYPE adhesion_api_responses_total counter",
                *(f'adhesion_api_responses_total{{status="{c}"}} {self.responses[c]}' for c in ("2xx", "3xx", "4xx", "5xx")),
                "# HELP adhesion_api_database_errors_total API requests that failed on a database error (answered 503).",
                "# TYPE adhesion_api_database_errors_total counter",
                f"adhesion_api_database_errors_total {self.database_errors}",
            ]
        return "\n".join(lines) + "\n"
