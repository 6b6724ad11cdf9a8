//! `POST /api/predictions`: `flumecal predict` as a service. A prediction runs a finished
//! calibration forward at its posterior draws (or its headline point, `samples = 1`) at an
//! angle, in its own thread, into `<dir>/predictions/<id>/` (the runs, `prediction.json`, a
//! band CSV and SVG per observable, exactly as `predict --out` writes them). When the angle is
//! one of the calibration's targets (a held-out one included), its uploaded measurements are
//! compared with the band.

use super::{fail, next_id, safe_name, Shared};
use crate::calibrate::config::CalibrationConfig;
use crate::io;
use crate::predict::{PredictRequest, Prediction};
use axum::body::Bytes;
use axum::extract::{Path as UrlPath, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

/// Most posterior draws one request may ask for.
pub const MAX_SAMPLES: usize = 256;
/// Most packings per draw one request may ask for.
pub const MAX_PACKINGS: usize = 8;

/// The body of `POST /api/predictions`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictionRequest {
    /// The finished calibration whose report the prediction draws from.
    pub calibration: String,
    /// Tilt (degrees) of the prediction.
    pub angle: f64,
    /// Posterior draws (default 16; 1: the report's headline point alone).
    #[serde(default = "default_samples")]
    pub samples: usize,
    /// Packings per draw (default 2).
    #[serde(default = "default_packings")]
    pub packings: usize,
    /// End time (s) at an angle without measurements (default: the first target's end).
    pub until: Option<f64>,
}

fn default_samples() -> usize {
    16
}

fn default_packings() -> usize {
    2
}

/// `GET /api/predictions/{id}` (and its `status.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictionStatus {
    /// Identifier (`p` and a number).
    pub id: String,
    /// The calibration it came from.
    pub calibration: String,
    /// `"running"`, `"done"` or `"failed"`.
    pub state: String,
    /// Tilt (degrees).
    pub angle: f64,
    /// Posterior draws asked for.
    pub samples: usize,
    /// Packings per draw.
    pub packings: usize,
    /// Whether the calibration's measurements at this angle are compared with the band.
    pub measured: bool,
    /// The prediction (bands, and the comparison with the measurements) once done.
    pub prediction: Option<Prediction>,
    /// Error message of a failed prediction.
    pub error: Option<String>,
}

/// The uploaded measurements of the calibration at `angle`, from its submitted config (which
/// still lists a held-out target).
fn measured_at(folder: &Path, angle: f64) -> Option<crate::calibrate::config::Target> {
    let cfg = CalibrationConfig::from_file(&folder.join("input/config.toml")).ok()?;
    cfg.targets
        .into_iter()
        .find(|t| (t.angle - angle).abs() < 1e-9)
}

/// Checks the request's numbers; the message names the field.
fn check(request: &PredictionRequest) -> std::result::Result<(), String> {
    crate::flume::validate_angle("angle", request.angle).map_err(|e| e.to_string())?;
    if !(1..=MAX_SAMPLES).contains(&request.samples) {
        return Err(format!("samples: must be 1 to {MAX_SAMPLES}"));
    }
    if !(1..=MAX_PACKINGS).contains(&request.packings) {
        return Err(format!("packings: must be 1 to {MAX_PACKINGS}"));
    }
    if let Some(u) = request.until {
        if !(u.is_finite() && u > 0.02 && u <= 60.0) {
            return Err("until: must be 0.02 to 60 s".into());
        }
    }
    Ok(())
}

/// `POST /api/predictions`.
pub(super) async fn submit(State(shared): State<Arc<Shared>>, body: Bytes) -> Response {
    let request: PredictionRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => return fail(StatusCode::BAD_REQUEST, format!("request body: {e}")),
    };
    if let Err(m) = check(&request) {
        return fail(StatusCode::BAD_REQUEST, m);
    }
    let status = match shared.done(&request.calibration) {
        Ok(s) => s,
        Err(response) => return response,
    };
    let folder = shared.dir.join(&status.id);
    let report_path = folder.join("out/report.json");
    // the same refusals as `flumecal predict` (no posterior, no draws), before any thread
    let refused = crate::predict::read_report(&report_path)
        .and_then(|r| crate::predict::draws_of(&r, &report_path, request.samples).map(|_| r));
    let report = match refused {
        Ok(r) => r,
        Err(e) => return fail(StatusCode::CONFLICT, e.to_string()),
    };
    let dir = shared.dir.join("predictions");
    let id = format!("p{:06}", next_id(&dir, 'p'));
    let out = dir.join(&id);
    let target = measured_at(&folder, request.angle);
    let mut record = PredictionStatus {
        id: id.clone(),
        calibration: status.id.clone(),
        state: "running".into(),
        angle: request.angle,
        samples: request.samples,
        packings: request.packings,
        measured: target.is_some(),
        prediction: None,
        error: None,
    };
    if let Err(e) = io::write_json(&out.join("status.json"), &record) {
        return fail(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
    }
    let predict = PredictRequest {
        report: report_path,
        angle: request.angle,
        out: out.clone(),
        samples: request.samples,
        packings: request.packings,
        data: target.as_ref().map(|t| t.data.clone()),
        profiles: target.as_ref().and_then(|t| t.profiles.clone()),
        tracers: target.as_ref().and_then(|t| t.tracers.clone()),
        front: target.as_ref().and_then(|t| t.front.clone()),
        until: request.until,
    };
    let workers = report.config.search.workers;
    std::thread::spawn(move || {
        let outcome = crate::calibrate::runner::LocalPool::new(workers)
            .and_then(|runner| crate::predict::predict(&predict, &runner, true));
        match outcome {
            Ok(p) => {
                record.state = "done".into();
                record.prediction = Some(p);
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

/// `GET /api/predictions/{id}`.
pub(super) async fn one(
    State(shared): State<Arc<Shared>>,
    UrlPath(id): UrlPath<String>,
) -> Response {
    if !safe_name(&id) {
        return fail(StatusCode::NOT_FOUND, "no such prediction");
    }
    match std::fs::read(shared.dir.join("predictions").join(&id).join("status.json")) {
        Ok(bytes) => ([(header::CONTENT_TYPE, "application/json")], bytes).into_response(),
        Err(_) => fail(StatusCode::NOT_FOUND, format!("no prediction {id}")),
    }
}

/// `GET /api/predictions/{id}/{file}`: `prediction.json`, and `<observable>.csv` and `.svg`
/// for area, profiles, tracers, front.
pub(super) async fn file(
    State(shared): State<Arc<Shared>>,
    UrlPath((id, file)): UrlPath<(String, String)>,
) -> Response {
    let kind = match file.rsplit_once('.') {
        Some((name, ext)) if ["area", "profiles", "tracers", "front"].contains(&name) => {
            match ext {
                "csv" => "text/csv",
                "svg" => "image/svg+xml",
                _ => "",
            }
        }
        _ if file == "prediction.json" => "application/json",
        _ => "",
    };
    if kind.is_empty() || !safe_name(&id) {
        return fail(
            StatusCode::NOT_FOUND,
            "files: prediction.json, {area,profiles,tracers,front}.{csv,svg}",
        );
    }
    match std::fs::read(shared.dir.join("predictions").join(&id).join(&file)) {
        Ok(bytes) => ([(header::CONTENT_TYPE, kind)], bytes).into_response(),
        Err(_) => fail(StatusCode::NOT_FOUND, format!("no {file} for {id} (yet)")),
    }
}
