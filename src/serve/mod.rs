//! `flumecal serve`: calibrations as a service, an HTTP API and a browser dashboard.
//!
//! Each calibration lives in `<dir>/<id>/`: `input/` (the uploaded config and the files it
//! names), `status.json` (its state) and `out/` (the store, report and plots, exactly as
//! `calibrate --out` writes them: it runs through the same code). A queue of worker threads
//! runs at most `max_running` at once. A server killed with kill -9 and started again finds
//! every queued and running calibration by its `status.json` and runs it again, which reuses
//! every stored evaluation: the report is the one an uninterrupted run gives.
//!
//! Routes (JSON unless said): `POST /api/calibrations` (multipart: a `config` part and one part
//! per file it names), `GET /api/calibrations`, `GET /api/calibrations/{id}`,
//! `GET /api/calibrations/{id}/events` (server-sent events), `GET .../report`,
//! `GET .../plots/{name}.svg`, `DELETE /api/calibrations/{id}` (cancel; finished evaluations
//! are kept), `POST /api/simulations` (a forward run from a calibration's best friction;
//! `GET /api/simulations/{id}` and its `area.csv`, `area.svg`, `summary.json`),
//! `POST /api/predictions` (bands from a calibration's posterior, see [`predictions`];
//! `GET /api/predictions/{id}` and its files), and the dashboard at `/`.

pub mod predictions;

use crate::calibrate::config::CalibrationConfig;
use crate::calibrate::{Evaluation, Listener, Stage};
use crate::contact::Friction;
use crate::error::{Error, Result};
use crate::io;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Multipart, Path as UrlPath, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use tokio::sync::broadcast;

/// Largest request (all parts together), bytes.
pub const MAX_REQUEST_BYTES: usize = 64 << 20;
/// Largest single uploaded file, bytes.
pub const MAX_PART_BYTES: usize = 32 << 20;

/// The dashboard page (embedded: nothing is fetched from elsewhere, no build step).
const DASHBOARD: &str = include_str!("dashboard.html");

/// How `flumecal serve` was started.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Address to bind.
    pub addr: SocketAddr,
    /// State folder.
    pub dir: PathBuf,
    /// Bearer token the API requires (required when binding beyond loopback).
    pub token: Option<String>,
    /// Calibrations run at once.
    pub max_running: usize,
}

/// The state of a calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationState {
    /// Waiting for a worker.
    Queued,
    /// Running.
    Running,
    /// Finished with a report.
    Done,
    /// Stopped by an error (see `error`).
    Failed,
    /// Cancelled by `DELETE`.
    Cancelled,
}

/// The best so far, as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestSoFar {
    /// (f_ss, f_sb, f_sw).
    pub friction: Friction,
    /// RMS of A/A0 (square root of the objective).
    pub rms: f64,
}

/// `GET /api/calibrations/{id}` (and `status.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Identifier.
    pub id: String,
    /// State.
    pub state: CalibrationState,
    /// Evaluations recorded in the current (or last) run of it.
    pub evaluations_done: usize,
    /// The budget.
    pub max_evaluations: usize,
    /// Best so far.
    pub best: Option<BestSoFar>,
    /// Error message of a failed calibration.
    pub error: Option<String>,
    /// Search strategy.
    pub strategy: String,
    /// Seconds since the Unix epoch when it was submitted.
    pub submitted: u64,
}

struct Shared {
    dir: PathBuf,
    token: Option<String>,
    statuses: Mutex<HashMap<String, Status>>,
    cancels: Mutex<HashMap<String, Arc<AtomicBool>>>,
    queue: Mutex<VecDeque<String>>,
    wake: Condvar,
    events: broadcast::Sender<(String, serde_json::Value)>,
}

impl Shared {
    /// The status of a finished calibration, or the response that refuses: 404 for none,
    /// 409 for one not done.
    #[allow(clippy::result_large_err)]
    fn done(&self, id: &str) -> std::result::Result<Status, Response> {
        let Some(status) = self.status(id) else {
            return Err(fail(StatusCode::NOT_FOUND, format!("no calibration {id}")));
        };
        if status.state != CalibrationState::Done {
            return Err(fail(
                StatusCode::CONFLICT,
                format!("calibration {} is {:?}, not done", status.id, status.state),
            ));
        }
        Ok(status)
    }

    fn status(&self, id: &str) -> Option<Status> {
        self.statuses
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .cloned()
    }

    /// Updates a status, persists it and tells the event stream.
    fn update(&self, id: &str, f: impl FnOnce(&mut Status), event: Option<serde_json::Value>) {
        let snapshot = {
            let mut all = self.statuses.lock().unwrap_or_else(|e| e.into_inner());
            let Some(s) = all.get_mut(id) else { return };
            f(s);
            s.clone()
        };
        let _ = io::write_json(&self.dir.join(id).join("status.json"), &snapshot);
        let mut value = event.unwrap_or_else(|| serde_json::json!({"kind": "state"}));
        value["status"] = serde_json::to_value(&snapshot).unwrap_or_default();
        let _ = self.events.send((id.to_string(), value));
    }
}

/// True for a file name an upload may have: letters, digits, `.`, `_`, `-`, not starting
/// with a dot, at most 100 characters (never a path).
pub fn safe_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 100
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

/// Runs the service until the process ends.
pub fn serve(options: ServeOptions) -> Result<()> {
    if !options.addr.ip().is_loopback() && options.token.is_none() {
        return Err(Error::config(
            "--token",
            format!(
                "binding {} reaches beyond this machine: give --token <secret> (clients send it as `Authorization: Bearer <secret>`)",
                options.addr
            ),
        ));
    }
    if options.max_running == 0 {
        return Err(Error::config("--max-running", "must be at least 1"));
    }
    std::fs::create_dir_all(&options.dir).map_err(|e| Error::io(&options.dir, e))?;
    let (events, _) = broadcast::channel(1024);
    let shared = Arc::new(Shared {
        dir: options.dir.clone(),
        token: options.token.clone(),
        statuses: Mutex::new(HashMap::new()),
        cancels: Mutex::new(HashMap::new()),
        queue: Mutex::new(VecDeque::new()),
        wake: Condvar::new(),
        events,
    });
    recover(&shared)?;
    for _ in 0..options.max_running {
        let shared = shared.clone();
        std::thread::spawn(move || worker(shared));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| Error::io(Path::new("tokio runtime"), e))?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(options.addr)
            .await
            .map_err(|e| Error::io(Path::new(&options.addr.to_string()), e))?;
        eprintln!(
            "flumecal serve: http://{} (state in {})",
            listener.local_addr().map_or(options.addr, |a| a),
            options.dir.display()
        );
        axum::serve(listener, router(shared))
            .await
            .map_err(|e| Error::io(Path::new("server"), e))
    })
}

/// Reads every `<dir>/<id>/status.json`; queued and running calibrations go (back) in the
/// queue, oldest first.
fn recover(shared: &Shared) -> Result<()> {
    let mut found: Vec<Status> = Vec::new();
    let entries = std::fs::read_dir(&shared.dir).map_err(|e| Error::io(&shared.dir, e))?;
    for entry in entries.flatten() {
        let path = entry.path().join("status.json");
        if let Ok(text) = std::fs::read_to_string(&path) {
            if let Ok(s) = serde_json::from_str::<Status>(&text) {
                found.push(s);
            }
        }
    }
    found.sort_by(|a, b| a.id.cmp(&b.id));
    let mut statuses = shared.statuses.lock().unwrap_or_else(|e| e.into_inner());
    let mut queue = shared.queue.lock().unwrap_or_else(|e| e.into_inner());
    for mut s in found {
        if matches!(
            s.state,
            CalibrationState::Queued | CalibrationState::Running
        ) {
            s.state = CalibrationState::Queued;
            queue.push_back(s.id.clone());
        }
        statuses.insert(s.id.clone(), s);
    }
    Ok(())
}

struct Progress<'a> {
    shared: &'a Shared,
    id: &'a str,
    cancel: Arc<AtomicBool>,
}

impl Listener for Progress<'_> {
    fn evaluation(&self, e: &Evaluation, best: Option<&Evaluation>) {
        let best = best.map(|b| BestSoFar {
            friction: b.friction,
            rms: b.objective.sqrt(),
        });
        let event = serde_json::json!({
            "kind": "evaluation",
            "index": e.index,
            "stage": e.stage,
            "friction": e.friction,
            "objective": e.objective,
            "repeat": e.stage == Stage::Repeat,
        });
        self.shared.update(
            self.id,
            |s| {
                s.evaluations_done = e.index;
                s.best = best;
            },
            Some(event),
        );
    }

    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }
}

fn worker(shared: Arc<Shared>) {
    loop {
        let id = {
            let mut queue = shared.queue.lock().unwrap_or_else(|e| e.into_inner());
            loop {
                if let Some(id) = queue.pop_front() {
                    break id;
                }
                queue = shared.wake.wait(queue).unwrap_or_else(|e| e.into_inner());
            }
        };
        if shared.status(&id).map(|s| s.state) != Some(CalibrationState::Queued) {
            continue; // cancelled while queued
        }
        let cancel = shared
            .cancels
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(id.clone())
            .or_default()
            .clone();
        shared.update(
            &id,
            |s| {
                s.state = CalibrationState::Running;
                s.evaluations_done = 0;
            },
            None,
        );
        let folder = shared.dir.join(&id);
        let outcome =
            CalibrationConfig::from_file(&folder.join("input/config.toml")).and_then(|cfg| {
                let runner = crate::calibrate::runner::LocalPool::new(cfg.search.workers)?;
                let listener = Progress {
                    shared: &shared,
                    id: &id,
                    cancel: cancel.clone(),
                };
                crate::calibrate::calibrate_with(
                    cfg,
                    &folder.join("out"),
                    &runner,
                    true,
                    &listener,
                    false,
                )
            });
        match outcome {
            Ok(report) => shared.update(
                &id,
                |s| {
                    s.state = CalibrationState::Done;
                    s.best = Some(BestSoFar {
                        friction: report.best.friction,
                        rms: report.best.rms,
                    });
                    s.evaluations_done = report.evaluations.len();
                },
                None,
            ),
            Err(Error::Interrupted) if cancel.load(Ordering::SeqCst) => {
                shared.update(&id, |s| s.state = CalibrationState::Cancelled, None)
            }
            Err(Error::Interrupted) => return, // the process is stopping: stays running
            Err(e) => shared.update(
                &id,
                |s| {
                    s.state = CalibrationState::Failed;
                    s.error = Some(e.to_string());
                },
                None,
            ),
        }
    }
}

fn router(shared: Arc<Shared>) -> Router {
    let api = Router::new()
        .route("/api/calibrations", get(list).post(submit))
        .route("/api/calibrations/{id}", get(one).delete(cancel))
        .route("/api/calibrations/{id}/events", get(events))
        .route("/api/calibrations/{id}/report", get(report))
        .route("/api/calibrations/{id}/plots/{name}", get(plot))
        .route("/api/simulations", axum::routing::post(simulate))
        .route("/api/simulations/{id}", get(simulation))
        .route("/api/simulations/{id}/{file}", get(simulation_file))
        .route("/api/predictions", axum::routing::post(predictions::submit))
        .route("/api/predictions/{id}", get(predictions::one))
        .route("/api/predictions/{id}/{file}", get(predictions::file))
        .layer(middleware::from_fn_with_state(shared.clone(), authorise));
    Router::new()
        .route("/", get(|| async { Html(DASHBOARD) }))
        .merge(api)
        .layer(DefaultBodyLimit::max(MAX_REQUEST_BYTES))
        .with_state(shared)
}

/// An error answer: status and `{"error": message}`.
fn fail(code: StatusCode, message: impl Into<String>) -> Response {
    (code, Json(serde_json::json!({"error": message.into()}))).into_response()
}

/// Checks `Authorization: Bearer <token>`, or `?token=` (for the browser's event streams
/// and images, which cannot send headers).
async fn authorise(
    State(shared): State<Arc<Shared>>,
    headers: HeaderMap,
    request: Request,
    next: Next,
) -> Response {
    if let Some(token) = &shared.token {
        let header_token = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::to_string);
        let query_token = request.uri().query().and_then(|q| {
            q.split('&')
                .find_map(|kv| kv.strip_prefix("token="))
                .map(|v| v.replace("%20", " "))
        });
        let given = header_token.or(query_token);
        if given.as_deref() != Some(token.as_str()) {
            return fail(
                StatusCode::UNAUTHORIZED,
                "missing or wrong `Authorization: Bearer <token>`",
            );
        }
    }
    next.run(request).await
}

async fn list(State(shared): State<Arc<Shared>>) -> Response {
    let mut all: Vec<Status> = shared
        .statuses
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .values()
        .cloned()
        .collect();
    all.sort_by(|a, b| a.id.cmp(&b.id));
    Json(all).into_response()
}

async fn one(State(shared): State<Arc<Shared>>, UrlPath(id): UrlPath<String>) -> Response {
    match shared.status(&id) {
        Some(s) => Json(s).into_response(),
        None => fail(StatusCode::NOT_FOUND, format!("no calibration {id}")),
    }
}

async fn cancel(State(shared): State<Arc<Shared>>, UrlPath(id): UrlPath<String>) -> Response {
    let Some(status) = shared.status(&id) else {
        return fail(StatusCode::NOT_FOUND, format!("no calibration {id}"));
    };
    match status.state {
        CalibrationState::Queued => {
            shared.update(&id, |s| s.state = CalibrationState::Cancelled, None)
        }
        CalibrationState::Running => {
            // stops after the runs in flight; the worker then marks it cancelled
            shared
                .cancels
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .entry(id.clone())
                .or_default()
                .store(true, Ordering::SeqCst);
        }
        _ => {}
    }
    Json(shared.status(&id)).into_response()
}

async fn report(State(shared): State<Arc<Shared>>, UrlPath(id): UrlPath<String>) -> Response {
    if shared.status(&id).is_none() {
        return fail(StatusCode::NOT_FOUND, format!("no calibration {id}"));
    }
    match std::fs::read(shared.dir.join(&id).join("out/report.json")) {
        Ok(bytes) => ([(header::CONTENT_TYPE, "application/json")], bytes).into_response(),
        Err(_) => fail(
            StatusCode::NOT_FOUND,
            "no report yet: the calibration has not finished",
        ),
    }
}

async fn plot(
    State(shared): State<Arc<Shared>>,
    UrlPath((id, name)): UrlPath<(String, String)>,
) -> Response {
    let stem = name.strip_suffix(".svg").unwrap_or("");
    if shared.status(&id).is_none() || !safe_name(stem) {
        return fail(StatusCode::NOT_FOUND, "no such plot");
    }
    match std::fs::read(shared.dir.join(&id).join("out").join(&name)) {
        Ok(bytes) => ([(header::CONTENT_TYPE, "image/svg+xml")], bytes).into_response(),
        Err(_) => fail(StatusCode::NOT_FOUND, format!("no plot {name} yet")),
    }
}

async fn events(State(shared): State<Arc<Shared>>, UrlPath(id): UrlPath<String>) -> Response {
    let Some(now) = shared.status(&id) else {
        return fail(StatusCode::NOT_FOUND, format!("no calibration {id}"));
    };
    let rx = shared.events.subscribe();
    let first = serde_json::json!({"kind": "state", "status": now});
    let stream =
        futures_util::stream::unfold((Some(first), rx, id), |(first, mut rx, id)| async move {
            if let Some(v) = first {
                let e = Event::default().data(v.to_string());
                return Some((Ok::<_, std::convert::Infallible>(e), (None, rx, id)));
            }
            loop {
                match rx.recv().await {
                    Ok((who, v)) if who == id => {
                        let e = Event::default().data(v.to_string());
                        return Some((Ok(e), (None, rx, id)));
                    }
                    Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return None,
                }
            }
        });
    Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response()
}

/// Checks that every path of an uploaded config stays inside its input folder.
fn check_paths(cfg: &CalibrationConfig, input: &Path) -> std::result::Result<(), String> {
    let inside = |p: &Path| {
        p.starts_with(input)
            && !p
                .components()
                .any(|c| matches!(c, std::path::Component::ParentDir))
    };
    for (k, t) in cfg.targets.iter().enumerate() {
        for (kind, f) in t.all_files() {
            if !inside(f) {
                let key = match kind {
                    crate::measure::observables::Observable::Area => "data",
                    other => other.name(),
                };
                return Err(format!(
                    "targets[{k}].{key}: `{}` is not an uploaded file (name files as they are uploaded, no folders)",
                    f.strip_prefix(input).unwrap_or(f).display()
                ));
            }
        }
    }
    if let Some(d) = &cfg.packing_dir {
        if !inside(d) {
            return Err("packing_dir: must be \".\" (the uploaded files) or left out".into());
        }
    }
    Ok(())
}

async fn submit(State(shared): State<Arc<Shared>>, mut multipart: Multipart) -> Response {
    let mut parts: Vec<(String, Bytes)> = Vec::new();
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => return fail(e.status(), format!("reading the upload: {}", e.body_text())),
        };
        let name = field.name().unwrap_or_default().to_string();
        if !safe_name(&name) {
            return fail(
                StatusCode::BAD_REQUEST,
                format!("part name `{name}`: only letters, digits, `.`, `_` and `-` (a file name, never a path)"),
            );
        }
        let bytes = match field.bytes().await {
            Ok(b) => b,
            Err(e) => {
                return fail(
                    e.status(),
                    format!("reading part `{name}`: {}", e.body_text()),
                )
            }
        };
        if bytes.len() > MAX_PART_BYTES {
            return fail(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!("part `{name}` is over {} MiB", MAX_PART_BYTES >> 20),
            );
        }
        if parts.iter().any(|(n, _)| *n == name) {
            return fail(
                StatusCode::BAD_REQUEST,
                format!("part `{name}` appears twice"),
            );
        }
        parts.push((name, bytes));
    }
    if !parts.iter().any(|(n, _)| n == "config") {
        return fail(
            StatusCode::BAD_REQUEST,
            "no `config` part (the calibration TOML)",
        );
    }
    let id = {
        let all = shared.statuses.lock().unwrap_or_else(|e| e.into_inner());
        let next = all
            .keys()
            .filter_map(|k| k.parse::<u64>().ok())
            .max()
            .unwrap_or(0)
            + 1;
        format!("{next:06}")
    };
    let folder = shared.dir.join(&id);
    let input = folder.join("input");
    if let Err(e) = std::fs::create_dir_all(&input) {
        return fail(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
    }
    for (name, bytes) in &parts {
        let file = if name == "config" {
            input.join("config.toml")
        } else {
            input.join(name)
        };
        if let Err(e) = io::write_atomic(&file, bytes) {
            return fail(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
        }
    }
    // the same checks as `calibrate --config`, messages with the upload's names
    let shown = |e: Error| e.to_string().replace(&format!("{}/", input.display()), "");
    let checked = CalibrationConfig::from_file(&input.join("config.toml"))
        .map_err(shown)
        .and_then(|cfg| {
            check_paths(&cfg, &input)?;
            cfg.clone().prepare().map_err(shown)?;
            Ok(cfg)
        });
    let cfg = match checked {
        Ok(c) => c,
        Err(message) => {
            let _ = std::fs::remove_dir_all(&folder);
            return fail(
                StatusCode::BAD_REQUEST,
                message.replace("config.toml", "config"),
            );
        }
    };
    let status = Status {
        id: id.clone(),
        state: CalibrationState::Queued,
        evaluations_done: 0,
        max_evaluations: cfg.search.max_evaluations,
        best: None,
        error: None,
        strategy: cfg.search.strategy.name().to_string(),
        submitted: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
    };
    if let Err(e) = io::write_json(&folder.join("status.json"), &status) {
        return fail(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
    }
    shared
        .statuses
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(id.clone(), status);
    shared
        .queue
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push_back(id.clone());
    shared.wake.notify_one();
    (StatusCode::CREATED, Json(serde_json::json!({"id": id}))).into_response()
}

/// `POST /api/simulations`: a forward run from a finished calibration's best friction.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationRequest {
    /// The calibration whose best friction, scene and first packing the run takes.
    pub calibration: String,
    /// End time (s); default: the last measured time of the target.
    pub until: Option<f64>,
    /// Which target's angle (degrees); default: the first target's.
    pub angle: Option<f64>,
}

/// `GET /api/simulations/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulationStatus {
    /// Identifier (`s` and a number).
    pub id: String,
    /// The calibration it came from.
    pub calibration: String,
    /// `"running"`, `"done"` or `"failed"`.
    pub state: String,
    /// (f_ss, f_sb, f_sw) it ran with.
    pub friction: Friction,
    /// Tilt (degrees).
    pub angle: f64,
    /// End time (s).
    pub until: f64,
    /// A/A0 at the end.
    pub final_area_ratio: Option<f64>,
    /// Error message of a failed run.
    pub error: Option<String>,
}

async fn simulate(State(shared): State<Arc<Shared>>, body: Bytes) -> Response {
    let request: SimulationRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => return fail(StatusCode::BAD_REQUEST, format!("request body: {e}")),
    };
    let status = match shared.done(&request.calibration) {
        Ok(s) => s,
        Err(response) => return response,
    };
    let folder = shared.dir.join(&status.id);
    let report_path = folder.join("out/report.json");
    // the scene, angle and friction as `simulate --report` takes them (its refusals too)
    let (scene, point_source) =
        match crate::commands::forward_scene(None, request.angle, None, Some(&report_path)) {
            Ok(s) => s,
            Err(e) => return fail(StatusCode::BAD_REQUEST, e.to_string()),
        };
    let report = match crate::predict::read_report(&report_path) {
        Ok(r) => r,
        Err(e) => {
            return fail(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("reading its report: {e}"),
            )
        }
    };
    let angle = scene.angle;
    let Some(t) = report.targets.iter().position(|t| t.angle == angle) else {
        return fail(
            StatusCode::BAD_REQUEST,
            "angle: not one of the calibration's targets",
        );
    };
    let until = request.until.unwrap_or(report.targets[t].end_time);
    if !(until.is_finite() && until > 0.0 && until <= 60.0) {
        return fail(StatusCode::BAD_REQUEST, "until: must be 0 to 60 s");
    }
    let seed = report.config.packing_seeds[0];
    let name = crate::packing::file_name(angle, seed);
    let packing = [
        folder.join("input").join(&name),
        folder.join("out/packings").join(&name),
    ]
    .into_iter()
    .find(|p| p.exists());
    let Some(packing) = packing else {
        return fail(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("the calibration's packing {name} is gone"),
        );
    };
    let sims = shared.dir.join("simulations");
    let next = next_id(&sims, 's');
    let id = format!("s{next:06}");
    let out = sims.join(&id);
    let mut record = SimulationStatus {
        id: id.clone(),
        calibration: status.id.clone(),
        state: "running".into(),
        friction: report.forward_point().0,
        angle,
        until,
        final_area_ratio: None,
        error: None,
    };
    if let Err(e) = io::write_json(&out.join("status.json"), &record) {
        return fail(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
    }
    let data = report.targets[t].data.clone();
    let calibration = status.id.clone();
    std::thread::spawn(move || {
        let options = crate::simulate::ForwardOptions {
            until,
            ptv_times: Vec::new(),
            frame_interval: None,
            ..Default::default()
        };
        let measured = data.exists().then_some(data.as_path());
        let source = format!("{point_source} (calibration {calibration})");
        let request = crate::commands::SimulateRequest {
            scene: &scene,
            packing_path: &packing,
            friction_source: &source,
            options: &options,
            out: &out,
            data: measured,
            quiet: true,
            force: true,
        };
        match crate::commands::simulate(&request) {
            Ok(summary) => {
                record.state = "done".into();
                record.final_area_ratio = summary.final_area_ratio;
            }
            Err(e) => {
                record.state = "failed".into();
                record.error = Some(e.to_string());
            }
        }
        let _ = io::write_json(&out.join("status.json"), &record);
    });
    (StatusCode::CREATED, Json(serde_json::json!({"id": id}))).into_response()
}

/// The next free number of the folders `<prefix><number>` in `dir` (1 for none).
fn next_id(dir: &Path, prefix: char) -> u64 {
    std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .filter_map(|e| {
                    e.file_name()
                        .to_str()
                        .and_then(|n| n.strip_prefix(prefix))
                        .and_then(|n| n.parse::<u64>().ok())
                })
                .max()
                .unwrap_or(0)
        })
        .unwrap_or(0)
        + 1
}

async fn simulation(State(shared): State<Arc<Shared>>, UrlPath(id): UrlPath<String>) -> Response {
    if !safe_name(&id) {
        return fail(StatusCode::NOT_FOUND, "no such simulation");
    }
    match std::fs::read(shared.dir.join("simulations").join(&id).join("status.json")) {
        Ok(bytes) => ([(header::CONTENT_TYPE, "application/json")], bytes).into_response(),
        Err(_) => fail(StatusCode::NOT_FOUND, format!("no simulation {id}")),
    }
}

async fn simulation_file(
    State(shared): State<Arc<Shared>>,
    UrlPath((id, file)): UrlPath<(String, String)>,
) -> Response {
    let kind = match file.as_str() {
        "area.csv" => "text/csv",
        "area.svg" => "image/svg+xml",
        "summary.json" => "application/json",
        _ => {
            return fail(
                StatusCode::NOT_FOUND,
                "files: area.csv, area.svg, summary.json",
            )
        }
    };
    if !safe_name(&id) {
        return fail(StatusCode::NOT_FOUND, "no such simulation");
    }
    match std::fs::read(shared.dir.join("simulations").join(&id).join(&file)) {
        Ok(bytes) => ([(header::CONTENT_TYPE, kind)], bytes).into_response(),
        Err(_) => fail(StatusCode::NOT_FOUND, format!("no {file} for {id} (yet)")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upload_names_are_file_names_only() {
        for ok in ["config", "area_19.csv", "a19_s1.csv", "x-1.json"] {
            assert!(safe_name(ok), "{ok}");
        }
        for bad in [
            "",
            "../x",
            "/etc/passwd",
            "a/b.csv",
            ".hidden",
            "..",
            "a\\b",
            "c:x",
        ] {
            assert!(!safe_name(bad), "{bad}");
        }
    }
}
