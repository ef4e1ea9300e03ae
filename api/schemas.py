"""Response and request bodies of the API (the shapes of ``docs/api.md``; ``docs/openapi.json`` is generated
from them).

The result models (:class:`Term`, :class:`SensorRow`, :class:`TargetRow`, :class:`CellRow`,
:class:`ReportOut`) describe the report JSON that :meth:`estimator.EstimationReport.to_json` writes and the
workers store: the routes return that JSON as stored (no re-serialisation), and the tests validate the
estimator's output and every response against these models and the OpenAPI document. They allow fields not
listed here (``additionalProperties``), so that a report of a newer schema version still validates; a test
holds every field that the estimator writes to a declared, described field.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, WithJsonSchema, model_serializer

from atcbias.db.models import ID_PATTERN, Job, RecordingRow
from atcbias.enums import ErrorCode, JobStatus

OPTIONS_REF = {"allOf": [{"$ref": "#/components/schemas/EstimationOptions"}]}
"""The options' schema (:data:`api.options.OptionsModel`, registered as a component by :mod:`api.app`)."""

OptionsField = Annotated[dict[str, Any], WithJsonSchema(OPTIONS_REF)]


# --------------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------------


class ErrorDetail(BaseModel):
    code: ErrorCode = Field(description="machine-readable error code (docs/api.md lists each with its status)")
    message: str = Field(description="what is wrong and how to fix it")
    details: dict[str, Any] = Field(
        default_factory=dict, description="structured context: file, row, column, option, limits, ..."
    )


class ErrorResponse(BaseModel):
    """Every error answer of the API."""

    error: ErrorDetail


# --------------------------------------------------------------------------------------------------
# Recordings and jobs
# --------------------------------------------------------------------------------------------------


class StoredFile(BaseModel):
    name: str = Field(description="the file name as uploaded")
    bytes: int = Field(description="size in bytes")


class FileIngestOut(BaseModel):
    """What one uploaded measurement file gave."""

    file: str = Field(description="the file name")
    format: str = Field(description="csv | csv.gz | parquet | asterix raw | asterix pcap | asterix pcapng (+ gzip)")
    records_read: int = Field(description="table rows, or decoded ASTERIX records of every category")
    rows_kept: int = Field(description="rows in the recording's tables")
    skipped: dict[str, int] = Field(
        default_factory=dict, description="what was dropped, by reason: a count of the data blocks, records or packets"
    )


class IngestWarning(BaseModel):
    """Something that loaded without error but loses or misplaces data (docs/recording.md lists the kinds)."""

    model_config = ConfigDict(extra="allow")

    kind: Literal["sensor_without_data", "channel_without_data", "unmatched_sac_sic", "channel_not_configured"]
    message: str = Field(description="the warning as a sentence, with what to change in sensors.json")
    sensor: str | None = Field(default=None, description="the sensor concerned (not for unmatched_sac_sic)")
    sensor_kind: str | None = Field(default=None, description="radar | adsb | wam (sensor_without_data)")
    channel: str | None = Field(default=None, description="psr | ssr | modes (channel warnings)")
    sac: int | None = Field(default=None, description="SAC of the sensor or of the unmatched records")
    sic: int | None = Field(default=None, description="SIC of the sensor or of the unmatched records")
    category: int | None = Field(default=None, description="ASTERIX category of the unmatched records")
    records: int | None = Field(default=None, description="records dropped (unmatched_sac_sic)")
    files: list[str] | None = Field(default=None, description="files holding them (unmatched_sac_sic)")
    plots: int | None = Field(default=None, description="plots kept on an unlisted channel (channel_not_configured)")

    @model_serializer(mode="wrap")
    def _only_the_fields_of_its_kind(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """A warning carries the fields of its kind only, as the ingest summary wrote it (no nulls added)."""
        return {k: v for k, v in handler(self).items() if v is not None}


class IngestOut(BaseModel):
    """The ingest summary of an upload: per file what was read, kept and skipped, and the warnings."""

    files: list[FileIngestOut]
    warnings: list[IngestWarning]


class RecordingOut(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: str
    tables: dict[str, int] = Field(description="rows per measurement table present (radar, adsb, wam)")
    sensors: list[str] = Field(description="sensor ids of sensors.json, in file order")
    created_at: datetime
    files: list[StoredFile] = Field(default_factory=list, description="the uploaded measurement files")
    bytes: int = Field(description="size of the upload (all files)")
    ingest: IngestOut | None = Field(
        default=None,
        description="what each file gave (records read, rows kept, skipped by reason), and "
        "warnings (sensors without data, SAC/SIC in the data without a sensor)",
    )

    @classmethod
    def of(cls, row: RecordingRow) -> RecordingOut:
        return cls(
            id=row.id,
            tables=dict(row.tables),
            sensors=list(row.sensors),
            created_at=row.created_at,
            files=[StoredFile(name=f["name"], bytes=f["bytes"]) for f in row.file_keys],
            bytes=row.total_bytes,
            ingest=row.ingest,
        )


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    recording_id: str = Field(description="id of a recording of this API key (32 hex digits)", pattern=ID_PATTERN)
    options: OptionsField | None = Field(
        default=None,
        description="estimation options (all optional); "
        "unknown options, wrong types and out-of-range values answer 422",
    )


class JobError(BaseModel):
    code: ErrorCode = Field(description="storage_error, estimation_failed, worker_error, ...")
    message: str


class JobOut(BaseModel):
    id: str
    recording_id: str
    status: JobStatus
    stage: str | None = Field(description="stage running or next (preparing, radar_track, adsb_wam, report, ...)")
    step: str | None = Field(
        default=None,
        description="what the stage is doing now, e.g. 'association: local_tracks' or 'radar pass 2 of 3' (null "
        "between steps and once the job has ended)",
    )
    progress: float = Field(
        ge=0.0,
        le=1.0,
        description="fraction of the whole run done, never decreasing: preparation 0-0.25, the estimator's "
        "passes 0.25-0.95, report and corrected tables 0.95-1",
    )
    error: JobError | None = Field(description="why a failed job failed; null otherwise")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    options: OptionsField = Field(description="the options in force (every field, defaults filled in)")
    iteration: int = Field(description="estimator iterations fused so far")
    chunks: int = Field(description="track chunks per iteration (spread over the workers)")
    links: dict[str, str] = Field(
        default_factory=dict,
        description="where the results are, once succeeded: report (JSON), report_html (the self-contained HTML page)",
    )

    @classmethod
    def of(cls, job: Job) -> JobOut:
        links = (
            {"report": f"/jobs/{job.id}/report", "report_html": f"/jobs/{job.id}/report.html"}
            if job.status is JobStatus.succeeded
            else {}
        )
        return cls(
            id=job.id,
            recording_id=job.recording_id,
            status=job.status,
            stage=job.stage,
            step=job.step,
            progress=min(max(job.progress, 0.0), 1.0),
            error=JobError(**job.error) if job.error else None,
            created_at=job.created_at,
            started_at=job.started_at,
            finished_at=job.finished_at,
            options=dict(job.options),
            iteration=job.iteration,
            chunks=job.chunks,
            links=links,
        )


# --------------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------------

Num = float | None
"""A number, or null where it is not finite (no estimate could be formed)."""

_OPEN = ConfigDict(extra="allow")


class Term(BaseModel):
    """One estimated quantity, in the unit of its name (``_m`` metres, ``_deg`` degrees, ``_s`` seconds,
    ``range_gain`` dimensionless)."""

    model_config = _OPEN

    estimate: Num = Field(description="the estimate")
    sigma: Num = Field(
        description="1-sigma of the estimate (docs/report.md: sigma = σ_post × sqrt(max(1, χ²/dof)) for radar "
        "terms, σ_post = crlb_sigma on radar-only data and in joint mode)"
    )
    ci95: tuple[Num, Num] = Field(description="95% band: estimate ∓ 1.96 sigma")
    crlb_sigma: Num = Field(
        default=None,
        description="Cramér-Rao bound 1-sigma of this term for this recording's "
        "sensors and traffic (the joint problem); null where not computed",
    )
    observable: bool = Field(
        default=True,
        description="false: the data cannot determine this term; estimate "
        "and sigma are then the prior's (do not use the number)",
    )
    reference: bool = Field(
        default=False,
        description="true: fixed by a convention, not estimated (e.g. the "
        "ADS-B time bias, which is the time reference: zero by definition)",
    )


class Noise(BaseModel):
    model_config = _OPEN

    range_m: Num = Field(description="1-sigma range noise, metres")
    azimuth_deg: Num = Field(description="1-sigma azimuth noise, degrees")


class ResidualStats(BaseModel):
    mean: float = Field(description="mean residual (radar plot − reference): Σe/N")
    rms: float = Field(description="root mean square residual: sqrt(Σe²/N)")


class ChannelAccuracy(BaseModel):
    """Residuals of one radar channel's plots against a reference — the fused reference trajectory (each segment
    fitted to all sensors of the aircraft) or the aircraft's own ADS-B position (``adsb_reference``) — over the
    plots counted."""

    model_config = _OPEN

    plots: int = Field(description="plots counted (N)")
    range_m: ResidualStats = Field(description="slant range residual, metres")
    azimuth_deg: ResidualStats = Field(description="azimuth residual, degrees")
    along_track_m: ResidualStats = Field(description="position residual along the track, metres")
    across_track_m: ResidualStats = Field(
        description="position residual across the track, metres (positive to the left of the track)"
    )


class AdsbAccuracy(BaseModel):
    """Radar plots of one channel against their own aircraft's ADS-B position, interpolated to the plot's time
    between two consecutive reports at most 5 s apart (never extrapolated), before and after correction, over
    the same plots (docs/report.md, accuracy against ADS-B)."""

    model_config = _OPEN

    plots: int = Field(
        description="plots with an ADS-B reference both before and after correction (0: no ADS-B in the "
        "recording, or none of the channel's plots has one; then both blocks are null)"
    )
    before_correction: ChannelAccuracy | None = Field(
        description="plots and ADS-B reports as recorded; null when plots is 0"
    )
    after_correction: ChannelAccuracy | None = Field(
        description="plots corrected with the estimated biases, ADS-B stamps with the aircraft's estimated "
        "ADS-B time bias; null when plots is 0"
    )


class Accuracy(BaseModel):
    model_config = _OPEN

    before_correction: ChannelAccuracy | None = Field(
        description="against the fused reference, first pass: biases not yet removed"
    )
    after_correction: ChannelAccuracy | None = Field(
        description="against the fused reference, last pass: estimated biases removed"
    )
    adsb_reference: AdsbAccuracy | None = Field(
        default=None,
        description="against the aircraft's own ADS-B, before and after correction (always written by this "
        "version; absent in reports of older versions)",
    )


class SensorRow(BaseModel):
    """One virtual sensor: a radar channel (``psr``, ``ssr``, ``modes``), an ADS-B or a WAM sensor."""

    model_config = _OPEN

    sensor: str = Field(description="sensor id of sensors.json")
    channel: Literal["psr", "ssr", "modes", "adsb", "wam"] = Field(description="radar channel, or adsb / wam")
    plots: int = Field(description="rows of this virtual sensor in the recording")
    targets: int = Field(description="aircraft seen by it")
    noise: Noise | None = Field(default=None, description="radar: estimated 1-sigma measurement noise")
    range_bias_m: Term | None = Field(default=None, description="radar: range offset, metres")
    range_gain: Term | None = Field(
        default=None, description="radar: range scale error, dimensionless (1e-6 = 1 ppm = 0.1 m at 100 km)"
    )
    azimuth_bias_deg: Term | None = Field(default=None, description="radar: azimuth offset, degrees")
    eccentricity_sin_deg: Term | None = Field(
        default=None, description="radar: azimuth eccentricity, coefficient of sin(azimuth), degrees"
    )
    eccentricity_cos_deg: Term | None = Field(
        default=None, description="radar: azimuth eccentricity, coefficient of cos(azimuth), degrees"
    )
    time_bias_s: Term | None = Field(
        default=None,
        description="how late the sensor's time stamps are, seconds, "
        "relative to the time reference (ADS-B row: the reference itself)",
    )
    plots_used: int | None = Field(default=None, description="rows that entered the estimation")
    plots_excluded: dict[str, int] | None = Field(
        default=None,
        description="radar: rows left out by reason (unlabelled, no_height, outside_segment, model_misfit)",
    )
    chi2_per_dof: Num = Field(
        default=None,
        description="radar: χ²/dof of the channel's residuals under its "
        "noise model (≈ 1 when the model fits; sigmas are widened by sqrt of it when > 1)",
    )
    accuracy: Accuracy | None = Field(
        default=None,
        description="radar: residuals before and after correction, against the fused reference and against ADS-B",
    )
    noise_scale: Num = Field(default=None, description="ADS-B: estimated noise as a multiple of the NACp sigma")
    fleet_spread_s: Num = Field(
        default=None,
        description="ADS-B: spread of the aircraft's ADS-B time biases, "
        "seconds (the sigma given to aircraft whose own bias is not observable)",
    )
    time_reference: str | None = Field(default=None, description="ADS-B: the time reference in force")
    noise_m: Num = Field(default=None, description="WAM: estimated 1-sigma position noise per axis, metres")
    cells: int | None = Field(default=None, description="WAM: cells with an X/Y bias estimate")


class TargetRow(BaseModel):
    """One aircraft; it carries only the terms that apply to it."""

    model_config = _OPEN

    target: str = Field(description="aircraft label (the recording's track label, or one made by association)")
    address: str | None = Field(default=None, description="ICAO 24-bit address, 6 hex digits")
    mode3a: str | None = Field(default=None, description="Mode 3/A code, 4 octal digits")
    ssr_transponder_delay_m: Term | None = Field(
        default=None, description="transponder delay in SSR (Mode A/C) replies, as range, metres (fleet mean zero)"
    )
    modes_transponder_delay_m: Term | None = Field(
        default=None, description="transponder delay in Mode S replies, as range, metres (fleet mean zero)"
    )
    adsb_time_bias_s: Term | None = Field(
        default=None,
        description="ADS-B latency of this aircraft, seconds: "
        "its reported position is where it was this long before the stamp",
    )
    plots: int | None = Field(default=None, description="radar plots of this aircraft used")


class CellRow(BaseModel):
    """X/Y bias of one WAM cell (x east, y north on the system stereographic plane)."""

    model_config = _OPEN

    sensor: str = Field(description="WAM sensor id")
    cell: tuple[int, int] = Field(
        description="cell indices (i, j): the cell spans [i, i+1) × [j, j+1) times cell_size_m on the system plane"
    )
    center_lat_deg: float = Field(description="latitude of the cell centre, WGS-84 degrees")
    center_lon_deg: float = Field(description="longitude of the cell centre, WGS-84 degrees")
    plots: int = Field(description="WAM reports in the cell")
    x_bias_m: Term = Field(description="east bias, metres")
    y_bias_m: Term = Field(description="north bias, metres")


class Software(BaseModel):
    model_config = _OPEN

    name: str
    version: str = Field(description="installed version of the product (unknown from a bare source tree)")


class ProjectionCenter(BaseModel):
    lat_deg: float
    lon_deg: float


class RecordingSummary(BaseModel):
    """The recording as the estimator saw it."""

    model_config = _OPEN

    span_utc: tuple[str, str] | None = Field(description="first and last time stamp of any table, ISO 8601 UTC")
    table_spans_utc: dict[str, tuple[str, str]] = Field(description="first and last time stamp per table")
    projection_center: ProjectionCenter = Field(description="tangent point of the system stereographic plane")
    date: str | None = Field(description="the UTC day of sensors.json (ASTERIX time of day), or null")
    sensors: list[dict[str, Any]] = Field(
        description="the sensors of sensors.json: id, kind, site, channels, sac/sic, ..."
    )
    tables: dict[str, int] = Field(description="rows per table")


# --------------------------------------------------------------------------------------------------
# Bias history across recordings and the change test (atcbias.history)
# --------------------------------------------------------------------------------------------------


class ChangeTest(BaseModel):
    """The change test between consecutive recordings of a sensor (docs/api.md, sensor history)."""

    statistic: str = Field(description="z = (x_b − x_a) / sqrt(σ_a² + σ_b²) of consecutive recordings a, b")
    threshold_z: float = Field(description="alert when |z| exceeds this (3)")
    p_value: str = Field(description="how p_value is computed: two-sided, 2·norm.sf(|z|)")
    false_alarm_rate: float = Field(
        description="P(|z| > threshold_z) for a Gaussian z: alerts per comparison when nothing changed (0.0027)"
    )


class EstimateRef(BaseModel):
    """One side of a comparison: the estimate of one job."""

    job_id: str
    recording_id: str
    recording_start_utc: datetime = Field(description="first time stamp of the job's recording, UTC")
    estimate: Num = Field(description="the term's estimate, in the unit of the term")
    sigma: Num = Field(description="its 1-sigma (the report's sigma)")


class Comparison(BaseModel):
    """The change test of one term between two consecutive recordings (docs/report.md, change alerts)."""

    delta: float = Field(description="the later estimate − the earlier one")
    combined_sigma: float = Field(description="sqrt(σ_earlier² + σ_later²)")
    z: float = Field(description="delta / combined_sigma")
    p_value: float = Field(description="two-sided p-value of z under no change: 2·norm.sf(|z|)")
    alert: bool = Field(description="|z| > threshold_z (3)")


class ChangeAlert(Comparison):
    """A comparison of one term between two consecutive recordings of a sensor; an alert when ``alert``."""

    sensor: str = Field(description="sensor id of sensors.json")
    job_id: str = Field(description="the job of the later recording (current.job_id)")
    channel: str = Field(description="radar channel (psr, ssr, modes), or adsb / wam")
    term: str = Field(description="term name (range_bias_m, azimuth_bias_deg, ...)")
    unit: str | None = Field(default=None, description="unit of the term (the report's units)")
    previous: EstimateRef = Field(description="the earlier recording's estimate")
    current: EstimateRef = Field(description="the later recording's estimate")
    change: float = Field(description="the same as delta (the service contract's name)")
    sigma: float = Field(description="the same as combined_sigma (the service contract's name)")


class TermChange(Comparison):
    """The comparison of a term with the same term of the previous recording."""

    previous_job_id: str = Field(description="the job of the previous recording")


class HistoryTerm(Term):
    """A term of the report (estimate, sigma, ci95, crlb_sigma, observable, reference), with its unit and its
    comparison with the previous recording."""

    unit: str | None = Field(default=None, description="unit of the term (the report's units)")
    change: TermChange | None = Field(
        default=None,
        description="comparison with the previous recording; null for the first point or when "
        "either side is unobservable or a reference, or the site changed",
    )


class Site(BaseModel):
    lat_deg: Num
    lon_deg: Num
    alt_m: Num


class HistoryPoint(BaseModel):
    """One channel of the sensor as one succeeded job estimated it; every term of the report's sensor row
    (the radar terms below, ``time_bias_s`` of ADS-B / WAM rows) as a :class:`HistoryTerm`."""

    model_config = _OPEN

    job_id: str
    recording_id: str
    job_finished_at: datetime | None = Field(description="when the job finished")
    span: tuple[datetime, datetime] = Field(description="first and last time stamp of the recording, UTC")
    recording_start_utc: datetime = Field(description="span[0] (the report's recording.span_utc[0])")
    recording_end_utc: datetime = Field(description="span[1]")
    site: Site | None = Field(description="the sensor's site in that recording's sensors.json")
    channel: str = Field(description="radar channel (psr, ssr, modes), or adsb / wam")
    range_bias_m: HistoryTerm | None = None
    range_gain: HistoryTerm | None = None
    azimuth_bias_deg: HistoryTerm | None = None
    eccentricity_sin_deg: HistoryTerm | None = None
    eccentricity_cos_deg: HistoryTerm | None = None
    time_bias_s: HistoryTerm | None = None


class SensorHistoryOut(BaseModel):
    """``GET /sensors/{sensor}/history``: the sensor's channels in this key's succeeded jobs, by recording
    start."""

    sensor: str
    test: ChangeTest
    total: int = Field(description="points matching the filters (also in X-Total-Count)")
    points: list[HistoryPoint] = Field(
        description="this page of points (one per job and channel), oldest recording first"
    )
    alerts: list[ChangeAlert] = Field(description="alerts whose later point is on this page")


class RecordingRef(BaseModel):
    job_id: str
    recording_id: str
    recording_start_utc: datetime
    recording_end_utc: datetime


class ChangeSensor(BaseModel):
    sensor: str
    previous: RecordingRef | None = Field(
        description="the latest earlier (by recording start) succeeded job of this key with this sensor; null: none"
    )
    compared: int = Field(description="terms compared")
    alerts: int = Field(description="of which alerts")
    history: str = Field(description="the sensor's history route")


class ChangeAlerts(BaseModel):
    """The report's ``change_alerts`` block (written by the worker when the job finishes)."""

    test: ChangeTest
    sensors: list[ChangeSensor] = Field(description="per sensor of the job: what it was compared with")
    alerts: list[ChangeAlert] = Field(description="the terms that moved beyond the test's threshold")


class AtmosphereParameter(BaseModel):
    """One parameter of the height model: its value and, where estimated, its sigma and observability."""

    model_config = _OPEN

    estimate: float | None = Field(description="value used by the height model")
    sigma: float | None = Field(
        description="1-sigma where estimated (from ADS-B/WAM geometric heights or the radar geometry), else null"
    )
    observable: bool | None = Field(
        description="where estimated: whether the data determine it (posterior variance below 1% of the prior)"
    )
    source: str = Field(
        description="adsb_wam (estimated from geometric heights), radar (estimated from the radar geometry), "
        "sensors.json, isa (nothing given: ISA, geoid 0) or ignored (atmosphere option ignore)"
    )


class AtmosphereBlock(BaseModel):
    """How flight levels became heights above the ellipsoid (option `atmosphere`): the height model and the day."""

    model_config = _OPEN

    mode: str = Field(description="the atmosphere option: auto, estimate, radar, fixed or ignore")
    used: str = Field(
        description="what was done: estimate (from ADS-B/WAM geometric heights), radar (from the radar geometry, "
        "jointly with the biases), fixed or ignore (what auto or estimate became)"
    )
    model: str = Field(
        description="convention (height = FL × 30.48 m) or physical (ISA with QNH, temperature deviation, geoid)"
    )
    qnh_hpa: AtmosphereParameter = Field(description="sea-level pressure QNH, hPa")
    temperature_deviation_k: AtmosphereParameter = Field(description="temperature deviation from ISA, K")
    geoid_undulation_m: AtmosphereParameter = Field(description="geoid height above the WGS-84 ellipsoid, m")
    plots: int | None = Field(default=None, description="radar plots that determined the day (radar)")
    reports: int | None = Field(default=None, description="ADS-B/WAM reports with both heights used (estimate)")
    aircraft: int | None = Field(default=None, description="aircraft among them (estimate)")
    residual_scale_m: dict[str, float | None] | None = Field(
        default=None, description="robust white scale of GNSS height − model height per kind (adsb, wam), m (estimate)"
    )
    aircraft_offset_sigma_m: dict[str, float | None] | None = Field(
        default=None, description="sigma of a per-aircraft constant offset of those heights per kind, m (estimate)"
    )
    outliers: int | None = Field(default=None, description="reports beyond the robust threshold (estimate)")


class PassRecord(BaseModel):
    """One Gauss-Newton pass (``iteration``, ``max_step_sigma``, ``chi2_per_dof``) or one staged ADS-B/WAM pass
    (``stage: adsb_wam``, ``adsb_wam_noise``)."""

    model_config = _OPEN

    iteration: int
    stage: str | None = Field(default=None, description="adsb_wam for the staged ADS-B/WAM pass, else absent")
    max_step_sigma: float | None = Field(default=None, description="largest parameter step in units of its sigma")
    chi2_per_dof: float | None = Field(default=None, description="weighted residual sum over its degrees of freedom")
    adsb_wam_noise: list[float] | None = Field(default=None, description="noise sigmas re-estimated in the pass")
    day: list[float] | None = Field(
        default=None,
        description="temperature deviation (K) and QNH (hPa) after the pass, when estimated from the radar geometry",
    )


class Diagnostics(BaseModel):
    """How the estimate was reached (docs/report.md)."""

    model_config = _OPEN

    mode: Literal["staged", "joint"]
    iterations: int = Field(description="Gauss-Newton passes of the radar stages")
    history: list[PassRecord] = Field(description="one record per pass")
    timings_s: dict[str, float] = Field(description="seconds per stage")
    plots_used: int = Field(description="radar plots in accepted constant-velocity segments")
    segments: int
    segments_rejected_model_misfit: int = Field(description="segments cut by the goodness-of-fit test")
    aircraft: int
    kinematics: str = Field(description="geodesic | plane")
    time_reference: str = Field(description="the convention that fixes the common time offset")
    radar_frame_shift_s: float | None = Field(default=None, description="shift applied to every radar time bias")
    association: dict[str, Any] | None = Field(
        default=None, description="rows associated and left out per table and channel, with reasons"
    )
    reassociation_changed_rows: int | None = Field(default=None, description="rows the second association moved")


class ReportOut(BaseModel):
    """The full report of a succeeded job."""

    model_config = _OPEN

    job: JobOut = Field(description="the job that produced the report (GET /jobs/{id})")
    schema_version: int | None = Field(default=None, description="version of the report layout (2: this one)")
    software: Software | None = Field(default=None, description="what produced the report")
    options: OptionsField | None = Field(default=None, description="the estimation options in force")
    recording: RecordingSummary | None = Field(
        default=None, description="the recording as the estimator saw it: time span, sensors, rows per table"
    )
    atmosphere: AtmosphereBlock | None = Field(
        default=None, description="the height model of flight levels and the day's atmosphere (estimated or given)"
    )
    units: dict[str, str] | None = Field(default=None, description="unit of every term name")
    sigma_definition: str | None = Field(default=None, description="how sigma and crlb_sigma are defined")
    ingest: IngestOut | None = Field(
        default=None,
        description="the ingest summary of the recording's upload "
        "(as in POST /recordings): what each file gave, skips, warnings",
    )
    sensors: list[SensorRow] = Field(description="one row per virtual sensor (radar channel, ADS-B, WAM)")
    targets: list[TargetRow] = Field(description="one row per aircraft")
    cells: list[CellRow] = Field(description="one row per WAM cell")
    diagnostics: Diagnostics | None = Field(
        default=None,
        description="mode, iterations and their history, "
        "stage timings, plot/segment/aircraft counts, time reference, association",
    )
    change_alerts: ChangeAlerts | None = Field(
        default=None,
        description="terms that moved since the previous recording of the same sensor and key by more than "
        "their combined uncertainty allows (|Δ| > 3·sqrt(σ₁²+σ₂²)); written when the job finished (absent in "
        "reports of older versions)",
    )


REPORT_SECTIONS: dict[str, type[BaseModel]] = {"sensors": SensorRow, "targets": TargetRow, "cells": CellRow}
"""Row model of each result section (``GET /jobs/{id}/{section}``)."""
SECTION_LISTS: dict[str, Any] = {"sensors": list[SensorRow], "targets": list[TargetRow], "cells": list[CellRow]}
"""The response type of each section's route (a JSON array of its rows)."""
