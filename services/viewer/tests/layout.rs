//! The shipped Foxglove layout (`config/foxglove/rig.json`) plots only
//! what the viewer (and a recording) carries: every panel's message path
//! names a topic of the table or the viewer's status, and a field of that
//! topic's message definition.

use std::collections::BTreeMap;
use std::path::Path;

use rig_viewer::status::{STATUS_TOPIC, ViewerStatus};

/// Each topic's field names, from the ros2msg definitions the viewer
/// advertises.
fn fields_by_topic() -> BTreeMap<String, Vec<String>> {
    fn fields<T: serde::Serialize + Default>() -> Vec<String> {
        rig_cdr::message_definition(&T::default())
            .expect("a definition")
            .lines()
            .filter_map(|l| l.split_whitespace().nth(1))
            .map(str::to_owned)
            .collect()
    }
    macro_rules! table {
        ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
            BTreeMap::from([
                $((<$ty as rig_msgs::topics::Topic>::SPEC.name.to_owned(), fields::<$ty>()),)*
                (STATUS_TOPIC.to_owned(), fields::<ViewerStatus>()),
            ])
        };
    }
    rig_msgs::for_each_topic!(table)
}

fn layout() -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/foxglove/rig.json");
    let text = std::fs::read_to_string(&path).expect("config/foxglove/rig.json");
    serde_json::from_str(&text).expect("the layout is JSON")
}

/// `topic.field` → (topic, field); the topic as Foxglove's message-path
/// grammar reads it (slashes, no leading one needed).
fn split(path: &str) -> (&str, &str) {
    path.split_once('.').unwrap_or((path, ""))
}

#[test]
fn every_path_of_the_layout_names_a_field_the_viewer_publishes() {
    let fields = fields_by_topic();
    let layout = layout();
    let panels = layout["configById"].as_object().expect("configById");
    let mut checked = 0;
    for (id, config) in panels {
        let mut paths: Vec<&str> = Vec::new();
        if let Some(plot) = config["paths"].as_array() {
            paths.extend(plot.iter().filter_map(|p| p["value"].as_str()));
        }
        if let Some(path) = config["path"].as_str() {
            paths.push(path);
        }
        if let Some(topic) = config["topicPath"].as_str() {
            assert!(fields.contains_key(topic), "{id}: topic {topic}");
            checked += 1;
        }
        for path in paths {
            let (topic, field) = split(path);
            let known = fields
                .get(topic)
                .unwrap_or_else(|| panic!("{id}: {path}: no topic {topic}"));
            assert!(
                known.iter().any(|f| f == field),
                "{id}: {path}: no field {field}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 12, "the layout has its panels ({checked} paths)");
}

#[test]
fn the_layout_has_the_panels_of_figures_9_and_10_and_the_status_indicators() {
    let layout = layout();
    let panels = layout["configById"].as_object().expect("configById");
    let plotted: Vec<&str> = panels
        .values()
        .filter_map(|c| c["paths"].as_array())
        .flatten()
        .filter_map(|p| p["value"].as_str())
        .collect();
    for wanted in [
        "rigstack/viewer/status.vehicle_speed_kmh",
        "rigstack/viewer/status.wheel_speed_kmh",
        "rigstack/sensor.load_cell_force_n",
        "rigstack/sensor.actuator_position_m",
        "rigstack/emulator.position_m",
        "rigstack/sensor.brake_pressure_bar",
        "rigstack/viewer/status.pressure_demand_bar",
        "rigstack/viewer/status.supply_pressure_bar",
        "rigstack/viewer/status.slip",
    ] {
        assert!(plotted.contains(&wanted), "{wanted} is plotted");
    }
    let indicators: Vec<&str> = panels
        .iter()
        .filter(|(id, _)| id.starts_with("Indicator!"))
        .filter_map(|(_, c)| c["path"].as_str())
        .collect();
    for wanted in ["run_state", "tripped", "brake_slot"] {
        assert!(
            indicators.contains(&format!("{STATUS_TOPIC}.{wanted}").as_str()),
            "an indicator of {wanted}"
        );
    }
    // Every panel the layout tree names is configured, and vice versa.
    fn leaves<'a>(node: &'a serde_json::Value, out: &mut Vec<&'a str>) {
        match node {
            serde_json::Value::String(id) => out.push(id),
            serde_json::Value::Object(split) => {
                leaves(&split["first"], out);
                leaves(&split["second"], out);
            }
            _ => panic!("a layout node is a panel id or a split: {node}"),
        }
    }
    let mut ids = Vec::new();
    leaves(&layout["layout"], &mut ids);
    ids.sort_unstable();
    let mut configured: Vec<&str> = panels.keys().map(String::as_str).collect();
    configured.sort_unstable();
    assert_eq!(ids, configured);
}
