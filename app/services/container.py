"""The service objects one app instance owns (created in the lifespan, reached via ``app.state.services``)."""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict

from app.db.models import MapRow
from app.services.captures import CaptureCache
from app.services.detect_batch import DETECT_BATCH_JOB_KIND, DetectBatchRunner
from app.services.jobs import JobRunner
from app.services.live import LiveHub, ViewerHub
from app.services.pipeline_bridge import Unavailable
from app.services.plan_pool import PlanPool
from app.services.trials import TRIAL_JOB_KIND, TrialRunner
from app.services.workers import WorkerRegistry

log = logging.getLogger(__name__)


class Services:
    """One service worker's objects. With PostgreSQL several workers share the database: ``registry``
    names this one (and tells whether others live), ``bus`` carries events and job notices between
    them (LISTEN/NOTIFY); with SQLite there is one worker and no bus."""

    def __init__(self, settings, engine, session_factory, blobs):
        self.settings, self.engine, self.session_factory, self.blobs = settings, engine, session_factory, blobs
        self.registry = WorkerRegistry(engine, session_factory)
        self.captures = CaptureCache(blobs)
        self.jobs = JobRunner(session_factory, blobs, settings.data_dir, settings.job_workers, self.registry,
                              settings.ray_address)
        self.bus = None
        if self.registry.shared:
            from app.services.event_bus import PgEventBus

            self.bus = PgEventBus(engine, self.registry.id, on_control=self.jobs.on_control).start()
            self.jobs.bus = self.bus
        self.plans = PlanPool(settings.plan_processes, settings.plan_threads, settings.plan_nice,
                              time_limit_s=settings.plan_time_limit_s)
        self.live = LiveHub(settings, session_factory, self)
        self.trials = TrialRunner(self)
        self.jobs.register(TRIAL_JOB_KIND, self.trials, on_abort=self.trials.aborted)
        self.detect_batch = DetectBatchRunner(self)
        self.jobs.register(DETECT_BATCH_JOB_KIND, self.detect_batch)
        self.viewers = ViewerHub()
        self.viser_scene = None
        self.foxglove = None
        self.demo_robot = None
        self.demo_captures = None  # the thread rendering the demo's captures (app.services.demo)
        self._maps: OrderedDict[tuple[int, int], object] = OrderedDict()
        self._maps_lock = threading.Lock()

    def occupancy_for(self, session, map_id: int | None):
        """The door's OccupancyMap for the planner, or None (no map, or pipeline.io.ros_map missing)."""
        if map_id is None:
            return None
        row = session.get(MapRow, map_id)
        if row is None:
            return None
        key = (row.id, row.version)
        with self._maps_lock:
            if key in self._maps:
                return self._maps[key]
        from app.services.maps import map_from_blob

        meta = {"resolution_m": row.resolution_m, "origin_xyyaw": row.origin_xyyaw,
                "occupied_thresh": row.occupied_thresh, "free_thresh": row.free_thresh, "negate": row.negate,
                "mode": row.mode}
        try:
            occupancy = map_from_blob(self.blobs.read(row.image_sha256, row.image_format), row.image_format, meta)
        except (Unavailable, ValueError, FileNotFoundError) as exc:
            log.warning("map %s unavailable to the planner: %s", map_id, exc)
            return None
        with self._maps_lock:
            self._maps[key] = occupancy
            while len(self._maps) > 4:
                self._maps.popitem(last=False)
        return occupancy

    def close(self) -> None:
        """Stop everything; one part failing to stop never keeps the others (the job runner above
        all: a runner left claiming would run the next app's jobs on a shared database)."""
        steps = [self.jobs.shutdown, self.detect_batch.close]
        if self.demo_robot is not None:
            steps.append(self.demo_robot.stop)
        if self.viser_scene is not None:
            steps.append(self.viser_scene.stop)
        if self.foxglove is not None:
            steps.append(self.foxglove.stop)
        steps += [self.viewers.close, self.live.shutdown, self.plans.close]
        if self.bus is not None:
            steps.append(self.bus.close)
        steps.append(self.registry.close)
        for step in steps:
            try:
                step()
            except Exception:  # noqa: BLE001
                log.exception("shutdown: %s did not stop cleanly", getattr(step, "__qualname__", step))
