//! Every shipped scenario loads, and a scenario's errors name the file and the field.

use fisheye_mocap_sitl::scenario::Scenario;

fn dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios")
}

#[test]
fn every_shipped_scenario_loads() {
    let mut n = 0;
    for e in std::fs::read_dir(dir()).unwrap().flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "toml") {
            let sc = Scenario::load(&p).unwrap_or_else(|e| panic!("{e}"));
            assert!(!sc.flown_vehicles().is_empty(), "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 9, "{n} scenarios");
    let pads = Scenario::load(&dir().join("pads.toml")).unwrap();
    let names: Vec<String> = pads.flown_vehicles().into_iter().map(|v| v.name).collect();
    assert_eq!(names, ["red", "green", "blue"]);
}

#[test]
fn a_second_vehicle_of_the_same_name_is_refused_and_constellations_fly_together() {
    let text = std::fs::read_to_string(dir().join("pads.toml")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let write = |name: &str, t: &str| {
        let p = tmp.path().join(name);
        std::fs::write(&p, t).unwrap();
        p
    };
    let same = write(
        "same.toml",
        &text.replace("name = \"blue\"", "name = \"red\""),
    );
    let e = Scenario::load(&same).unwrap_err().to_string();
    assert!(
        e.contains("same.toml") && e.contains("more_vehicles[1].name"),
        "{e}"
    );
    // Constellations beside each other: each vehicle's LEDs, tracked by its centre of gravity.
    let crossing = Scenario::load(&dir().join("crossing.toml")).unwrap();
    let v = crossing.flown_vehicles();
    assert_eq!(
        v.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(),
        ["amber", "cyan"]
    );
    assert!(v
        .iter()
        .all(|v| v.leds_flu.len() == 4 && v.light_flu == nalgebra::Vector3::zeros()));
}
