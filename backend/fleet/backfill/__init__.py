"""Backfilling days of simulated fleet history into the database (``adhesion fleet --backfill``).

Running the estimators on every simulated second of months of history is far too slow, so a
library of short simulated runs is estimated once (:mod:`.library`) and its per-second estimates
are reused along each vehicle's diagram (:mod:`.diagram`) under the conditions the live fleet
meets (:mod:`.synthesis`), then summarised into passes and rollups (:mod:`.aggregate`) and written
in bulk (:mod:`.runner`). Design and variation: docs/backfill.md.
"""
