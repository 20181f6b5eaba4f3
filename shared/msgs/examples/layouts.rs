//! Prints the wire layouts of every message as JSON: size, alignment,
//! iceoryx2 type name and each field's name, offset, size and type, the
//! topic table, and the enum codes. The Python package's test
//! (`python/tests/test_messages.py`, run by `tests/python.rs`) compares its
//! ctypes structs with this output, so the layouts come from the compiler,
//! not from the docs:
//!
//! ```sh
//! cargo run -q -p rig-msgs --example layouts > layouts.json
//! ```
//!
//! It fails (panics) if a message's listed fields leave a byte of it
//! uncovered or overlap: the wire has explicit padding, so a field added to
//! a struct and not here shows as a hole.

use core::mem::{align_of, offset_of, size_of};
use std::fmt::Write as _;

use rig_msgs::topics::{TOPICS, Topic};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, ControllerKind, EmulatorState, Heartbeat, Phase,
    RunControl, SafetyState, SensorFrame, SequenceState, ValveState, ZeroCopySend, role,
    safe_state_cause, slot, slot_event, status, trip,
};

/// One field: name, offset, size and Rust type.
struct Field {
    name: &'static str,
    offset: usize,
    size: usize,
    ty: &'static str,
}

/// The size and type of the field `get` reads, from its type alone.
fn field_of<T, F>(_get: fn(&T) -> &F) -> (usize, &'static str) {
    (size_of::<F>(), std::any::type_name::<F>())
}

/// The JSON of one message: `$name { field, ... }` lists every field.
macro_rules! message {
    ($out:expr, $name:ident { $($field:ident),* $(,)? }) => {{
        let fields = vec![$({
            let (size, ty) = field_of::<$name, _>(|m| &m.$field);
            Field { name: stringify!($field), offset: offset_of!($name, $field), size, ty }
        }),*];
        // SAFETY: `type_name` only returns the derive's constant string.
        let type_name = unsafe { <$name as ZeroCopySend>::type_name() };
        write_message(
            $out,
            stringify!($name),
            type_name,
            size_of::<$name>(),
            align_of::<$name>(),
            &fields,
        );
    }};
}

fn write_message(
    out: &mut Vec<String>,
    name: &str,
    type_name: &str,
    size: usize,
    align: usize,
    fields: &[Field],
) {
    let mut end = 0;
    for f in fields {
        assert_eq!(
            f.offset, end,
            "{name}.{}: a hole or an overlap before it (a field missing here?)",
            f.name
        );
        end = f.offset + f.size;
    }
    assert_eq!(end, size, "{name}: fields end at {end} of {size} bytes");
    let fields: Vec<String> = fields
        .iter()
        .map(|f| {
            format!(
                "{{\"name\": \"{}\", \"offset\": {}, \"size\": {}, \"type\": \"{}\"}}",
                f.name, f.offset, f.size, f.ty
            )
        })
        .collect();
    out.push(format!(
        "    {{\"name\": \"{name}\", \"type_name\": \"{type_name}\", \"size\": {size}, \
         \"align\": {align},\n     \"fields\": [\n      {}\n     ]}}",
        fields.join(",\n      ")
    ));
}

/// The topic table's entries with their payload types' names.
macro_rules! topics {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
        vec![$({
            let spec = <$ty as Topic>::SPEC;
            // SAFETY: as above.
            let type_name = unsafe { <$ty as ZeroCopySend>::type_name() };
            format!(
                "    {{\"name\": \"{}\", \"field\": \"{}\", \"type_name\": \"{}\", \
                 \"max_publishers\": {}, \"max_subscribers\": {}, \"max_buffer\": {}, \
                 \"per_tick\": {}}}",
                spec.name,
                stringify!($field),
                type_name,
                spec.max_publishers,
                spec.max_subscribers,
                spec.max_buffer,
                spec.per_tick()
            )
        }),*]
    };
}

/// `"code": "name"` pairs of a code table, from code 0 up to the first
/// code the table names `unknown`.
fn codes<C: Copy + TryFrom<u64>>(name: fn(C) -> &'static str) -> String {
    let mut pairs = Vec::new();
    for code in 0u64.. {
        let Ok(c) = C::try_from(code) else { break };
        let n = name(c);
        if n == "unknown" {
            break;
        }
        pairs.push(format!("\"{code}\": \"{n}\""));
    }
    format!("{{{}}}", pairs.join(", "))
}

fn main() {
    let mut messages = Vec::new();
    let out = &mut messages;
    message!(
        out,
        SensorFrame {
            tick,
            time_s,
            load_cell_force_n,
            actuator_position_m,
            actuator_velocity_m_per_s,
            drum_speed_m_per_s,
            drum_distance_m,
            wheel_speed_rad_per_s,
            brake_pressure_bar,
            status,
            safe_state_cause,
        }
    );
    message!(
        out,
        ActuatorCommand {
            tick,
            time_s,
            value,
            mode,
            padding
        }
    );
    message!(
        out,
        EmulatorState {
            tick,
            time_s,
            position_m,
            velocity_m_per_s,
            load_transfer_n,
            drum_decel_m_per_s2,
        }
    );
    message!(
        out,
        BrakeCommand {
            tick,
            time_s,
            supply_pressure_bar,
            pressure_demand_bar,
            controller,
            valves,
            phase,
            slot,
            padding,
        }
    );
    message!(
        out,
        SequenceState {
            tick,
            time_s,
            supply_pressure_bar,
            phase_start_s,
            phase,
            slot,
            padding,
        }
    );
    message!(
        out,
        SafetyState {
            tick,
            time_s,
            trip_tick,
            trip_value,
            select_sequence,
            trip_reason,
            tripped,
            brake_slot,
            active_slot,
            standby_slot,
            slot_event,
            padding,
        }
    );
    message!(
        out,
        Heartbeat {
            tick,
            time_s,
            counter,
            lost_samples,
            deadline_misses,
            pid,
            role,
            state,
            run,
            log_drops,
        }
    );
    message!(
        out,
        RunControl {
            sequence,
            command,
            slot,
            run,
            padding,
            tick
        }
    );
    message!(
        out,
        BrakeSelect {
            sequence,
            from_tick,
            active_slot,
            standby_slot,
            padding
        }
    );

    let topics = rig_msgs::for_each_topic!(topics);
    assert_eq!(topics.len(), TOPICS.len());

    let mut text = String::new();
    let status_bits = [
        ("END_STOP", status::END_STOP),
        ("FORCE_SATURATED", status::FORCE_SATURATED),
        ("SAFE_STATE", status::SAFE_STATE),
        ("RUN_COMPLETE", status::RUN_COMPLETE),
        ("DEGRADED", status::DEGRADED),
        ("SIMULATED", status::SIMULATED),
        ("IDLE", status::IDLE),
        ("DRIVE_FAULT", status::DRIVE_FAULT),
    ]
    .map(|(n, bit)| format!("\"{n}\": {bit}"))
    .join(", ");
    let names = |pairs: Vec<(u8, &str)>| {
        let pairs: Vec<String> = pairs
            .iter()
            .map(|(c, n)| format!("\"{c}\": \"{n}\""))
            .collect();
        format!("{{{}}}", pairs.join(", "))
    };
    let phases = names(Phase::ALL.map(|p| (p as u8, p.as_str())).to_vec());
    let valves = names(
        ValveState::ALL
            .map(|v| (rig_msgs::valves_code(v), v.as_str()))
            .to_vec(),
    );
    let controllers = names(ControllerKind::ALL.map(|c| (c as u8, c.as_str())).to_vec());
    let _ = writeln!(text, "{{");
    let _ = writeln!(text, "  \"messages\": [\n{}\n  ],", messages.join(",\n"));
    let _ = writeln!(text, "  \"topics\": [\n{}\n  ],", topics.join(",\n"));
    let _ = writeln!(text, "  \"codes\": {{");
    let _ = writeln!(text, "    \"status\": {{{status_bits}}},");
    let _ = writeln!(text, "    \"phase\": {phases},");
    let _ = writeln!(text, "    \"valves\": {valves},");
    let _ = writeln!(text, "    \"controller\": {controllers},");
    let _ = writeln!(text, "    \"trip\": {},", codes::<u32>(trip::name));
    let _ = writeln!(
        text,
        "    \"safe_state_cause\": {},",
        codes::<u32>(safe_state_cause::name)
    );
    let _ = writeln!(
        text,
        "    \"slot_event\": {},",
        codes::<u8>(slot_event::name)
    );
    let _ = writeln!(text, "    \"role\": {},", codes::<u8>(role::name));
    let _ = writeln!(text, "    \"slot_none\": {},", slot::NONE);
    let _ = writeln!(text, "    \"idle_tick_base\": {}", rig_msgs::IDLE_TICK_BASE);
    let _ = writeln!(text, "  }}");
    let _ = writeln!(text, "}}");
    print!("{text}");
}
