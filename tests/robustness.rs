//! Bad input never panics and always names the file, line and field; numerical failure is
//! detected and explained (issue: robustness).

use flumecal::calibrate::config::CalibrationConfig;
use flumecal::contact::{ContactModel, ContactTable, Material, PairInput, PairKind};
use flumecal::engine::walls::closed_box;
use flumecal::engine::{EngineSettings, Particles, Simulation};
use flumecal::flume::{locate_in_toml, parse_toml, Scene};
use flumecal::measure::{curve, profiles, trajectories};
use flumecal::packing;
use flumecal::Error;
use proptest::prelude::*;
use std::path::Path;

/// Every loader on the same text: Ok or an error that names the file; never a panic.
fn all_loaders(text: &str) -> Vec<Result<(), Error>> {
    let f = Path::new("input.csv");
    let toml = Path::new("input.toml");
    let scene = Scene::default();
    vec![
        curve::parse_area_curve(f, text).map(|_| ()),
        profiles::parse_measured_profiles(f, text).map(|_| ()),
        trajectories::parse_tracers(f, text).map(|_| ()),
        packing::parse(f, text, &scene).map(|_| ()),
        // as `from_file` reads them: a setting out of range is located in the file
        parse_toml::<Scene>(toml, text)
            .and_then(|s| s.validate().map_err(|e| locate_in_toml(toml, text, e)))
            .map(|_| ()),
        parse_toml::<CalibrationConfig>(toml, text)
            .and_then(|c| c.validate().map_err(|e| locate_in_toml(toml, text, e)))
            .map(|_| ()),
    ]
}

fn assert_named(text: &str) {
    for r in all_loaders(text) {
        if let Err(e) = r {
            let m = e.to_string();
            assert!(
                m.contains("input.csv") || m.contains("input.toml"),
                "error does not name the file: {m}"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
        assert_named(&text);
    }

    #[test]
    fn csv_like_text_never_panics(rows in proptest::collection::vec(
        proptest::collection::vec(prop_oneof![
            Just("t".to_string()), Just("area_ratio".to_string()), Just("x".to_string()),
            Just("NaN".to_string()), Just("1e400".to_string()), Just("".to_string()),
            "-?[0-9]{1,3}(\\.[0-9]{1,4})?", "[a-z]{1,4}"
        ], 0..6), 0..8),
        sep in prop_oneof![Just(","), Just(";"), Just("\t")],
        crlf in any::<bool>()) {
        let eol = if crlf { "\r\n" } else { "\n" };
        let text: String = rows.iter().map(|r| r.join(sep) + eol).collect();
        assert_named(&text);
    }
}

fn curve_error(text: &str) -> String {
    curve::parse_area_curve(Path::new("area.csv"), text)
        .unwrap_err()
        .to_string()
}

#[test]
fn listed_bad_inputs_get_precise_errors() {
    let cases: [(&str, &str); 9] = [
        ("", "area.csv: field `header`: file is empty"),
        ("t,area_ratio\n", "area.csv: field `t`: 0 data points"),
        ("t;area_ratio\n0;1\n", "area.csv:1: field `header`"),
        (
            "t,area_ratio,extra\n0,1,2\n",
            "area.csv:1: field `extra`: unknown column",
        ),
        (
            "t,area_ratio\n0,1\n0.1,abc\n0.2,0.5\n",
            "area.csv:3: field `area_ratio`: `abc` is not a number",
        ),
        (
            "t,area_ratio\n0,1\n0.1,1e400\n0.2,0.5\n",
            "area.csv:3: field `area_ratio`: `1e400` is not a finite number",
        ),
        (
            "t,area_ratio\n0,1\n0.1,0.9\n0.1,0.8\n",
            "area.csv:4: field `t`: time 0.1 s repeats line 3",
        ),
        (
            "t,area_ratio\n0,1\n0.1,0.9,7\n0.2,0.8\n",
            "area.csv:3: field `row`: 3 values",
        ),
        (
            "t,area_ratio\n0,1\n0.2,0.9\n0.1,0.8\n",
            "area.csv:4: field `t`",
        ),
    ];
    for (text, expect) in cases {
        let e = curve_error(text);
        assert!(e.contains(expect), "`{e}` should contain `{expect}`");
    }
    // a BOM and CRLF line ends are fine
    let ok = curve::parse_area_curve(
        Path::new("area.csv"),
        "\u{feff}t,area_ratio\r\n0,1\r\n0.1,0.9\r\n0.2,0.8\r\n",
    );
    assert_eq!(ok.unwrap().times.len(), 3);
    // unknown keys in a scene or calibration file name the key and the line
    let e = parse_toml::<Scene>(Path::new("s.toml"), "angle = 19\ntimestep = 1e-6\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("s.toml:2") && e.contains("timestep"), "{e}");
    let e = parse_toml::<CalibrationConfig>(Path::new("c.toml"), "[search]\ngrid = [2,2,2]\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("c.toml:2") && e.contains("grid"), "{e}");
    // partial tables keep the defaults of what they leave out; unknown keys in them are errors
    let s: Scene = parse_toml(
        Path::new("s.toml"),
        "[materials.sphere]\npoisson_ratio = 0.3\n[pairs.sphere_base]\nfriction = 0.4\n",
    )
    .unwrap();
    let d = Scene::default();
    assert_eq!(s.materials.sphere.poisson_ratio, 0.3);
    assert_eq!(
        (
            s.materials.sphere.youngs_modulus,
            s.materials.sphere.density
        ),
        (
            d.materials.sphere.youngs_modulus,
            d.materials.sphere.density
        )
    );
    assert_eq!(
        (s.materials.base, s.materials.wall),
        (d.materials.base, d.materials.wall)
    );
    assert_eq!(s.pairs.sphere_base.friction, 0.4);
    assert_eq!(
        s.pairs.sphere_base.restitution,
        d.pairs.sphere_base.restitution
    );
    assert_eq!(s.pairs.sphere_sphere, d.pairs.sphere_sphere);
    let e = parse_toml::<Scene>(Path::new("s.toml"), "[pairs.sphere_wall]\nfricton = 0.4\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("s.toml:2") && e.contains("fricton"), "{e}");
    // an array of the wrong length too
    let e =
        parse_toml::<CalibrationConfig>(Path::new("c.toml"), "[bounds]\nf_ss = [0.1, 0.2, 0.3]\n")
            .unwrap_err()
            .to_string();
    assert!(
        e.contains("c.toml:2: field `bounds.f_ss`") && e.contains("3"),
        "{e}"
    );
    let e =
        parse_toml::<CalibrationConfig>(Path::new("c.toml"), "[search]\ngrid_levels = [2, 2]\n")
            .unwrap_err()
            .to_string();
    assert!(e.contains("c.toml:2: field `search.grid_levels`"), "{e}");
    // a value of the wrong type names its key and line
    let e = parse_toml::<Scene>(
        Path::new("s.toml"),
        "# a scene\n[reservoir]\nlength = \"x\"\n",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("s.toml:3: field `reservoir.length`"), "{e}");
    // so does a value out of range, in a scene file and in a calibration file's scene
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.toml");
    std::fs::write(
        &path,
        "angle = 19\n\n[reservoir]\nwidth = 0.1\nlength = -1\n",
    )
    .unwrap();
    let e = Scene::from_file(&path).unwrap_err().to_string();
    assert!(e.contains("s.toml:5: field `reservoir.length`"), "{e}");
    let path = dir.path().join("c.toml");
    let text = "[[targets]]\nangle = 19\ndata = \"a.csv\"\n[bounds]\nf_ss = [-0.1, 0.5]\n";
    std::fs::write(&path, text).unwrap();
    let e = CalibrationConfig::from_file(&path).unwrap_err().to_string();
    assert!(e.contains("c.toml:5: field `bounds.f_ss`"), "{e}");
    // a posterior refinement that leaves the search no room names itself and its line
    let text = "[[targets]]\nangle = 19\ndata = \"a.csv\"\n[search]\nmax_evaluations = 40\n[posterior]\nevaluations = 37\n";
    std::fs::write(&path, text).unwrap();
    let e = CalibrationConfig::from_file(&path).unwrap_err().to_string();
    assert!(
        e.contains("c.toml:7: field `posterior.evaluations`") && e.contains("fewer than 5 runs"),
        "{e}"
    );
    // the scene's key, not a target's of the same name; keys inside multi-line arrays and
    // inline tables are not taken for keys
    let text = "[[targets]]\nangle = 19\ndata = \"a.csv\"\n[scene]\nangle = 70\n";
    std::fs::write(&path, text).unwrap();
    let e = CalibrationConfig::from_file(&path).unwrap_err().to_string();
    assert!(e.contains("c.toml:5: field `angle`"), "{e}");
    let text = "targets = [\n  { angle = \"x\", data = \"a.csv\" },\n]\n";
    let e = parse_toml::<CalibrationConfig>(Path::new("c.toml"), text)
        .unwrap_err()
        .to_string();
    assert!(!e.contains("{ angle"), "{e}");
}

#[test]
fn an_unstable_time_step_is_caught_with_time_sphere_and_advice() {
    let inputs = [PairInput {
        restitution: 0.9,
        friction: 0.3,
    }; 3];
    let table = ContactTable::derive(
        &ContactModel::default(),
        &Material::GLASS,
        &Material::ALUMINIUM,
        &Material::GLASS,
        0.008,
        inputs,
    );
    let tau = table.get(PairKind::SphereSphere).contact_time;
    let mut p = Particles::default();
    for k in 0..40u32 {
        p.push(
            k,
            [
                0.02 + 0.0161 * (k % 5) as f64,
                0.0081 + 0.0161 * (k / 5) as f64,
                0.02,
            ],
            0.008,
            2540.0,
        );
    }
    let settings = EngineSettings {
        time_step: 0.9 * tau,
        check_every: 10,
        ..Default::default()
    };
    let mut sim =
        Simulation::new(p, closed_box([0.0; 3], [0.12, 0.3, 0.04]), table, settings).unwrap();
    let err = (0..20_000)
        .find_map(|_| sim.step().err())
        .expect("a step of 0.9 tau must fail");
    let Error::Numerical {
        time, what, advice, ..
    } = &err
    else {
        panic!("{err}")
    };
    assert!(*time > 0.0);
    assert!(advice.contains("time step"), "{advice}");
    assert!(!what.is_empty());
}
