use super::*;
use std::path::Path;

use crate::apply::judge;
use crate::inspect::{is_mlocked, parse_stat, status_kb};
use clap::Parser;

fn thread(tid: u32, name: &str, policy: Policy, priority: u32, cpus: &[usize]) -> ThreadGrant {
    ThreadGrant {
        tid,
        name: name.to_owned(),
        policy,
        priority,
        cpus: cpus.to_vec(),
    }
}

fn full_request() -> RealtimeRequest {
    RealtimeRequest {
        cpu_affinity: Some(vec![1]),
        sched_fifo_priority: Some(80),
        mlockall: true,
    }
}

fn granted() -> ProcessGrant {
    ProcessGrant {
        pid: 42,
        threads: vec![
            thread(42, "rig-emulator", Policy::Fifo, 80, &[1]),
            thread(43, "writer", Policy::Fifo, 80, &[1]),
        ],
        mlocked: true,
        vm_locked_kb: 9000,
        vm_rss_kb: 8000,
    }
}

#[test]
fn the_process_set_keys_deserialize_into_a_request() {
    let request: RealtimeRequest =
        toml::from_str("cpu_affinity = [1]\nsched_fifo_priority = 80\nmlockall = true\n")
            .expect("valid keys");
    assert_eq!(request, full_request());
    let empty: RealtimeRequest = toml::from_str("").expect("every key is optional");
    assert!(empty.is_empty());
}

#[test]
fn a_misspelt_key_is_refused_by_name() {
    let err = toml::from_str::<RealtimeRequest>("cpu_afinity = [1]\n").unwrap_err();
    assert!(err.to_string().contains("cpu_afinity"), "{err}");
}

#[test]
fn validation_errors_name_the_field() {
    let online = [0, 1];
    let cases = [
        (
            RealtimeRequest {
                sched_fifo_priority: Some(0),
                ..Default::default()
            },
            "sched_fifo_priority",
        ),
        (
            RealtimeRequest {
                sched_fifo_priority: Some(100),
                ..Default::default()
            },
            "sched_fifo_priority",
        ),
        (
            RealtimeRequest {
                cpu_affinity: Some(vec![]),
                ..Default::default()
            },
            "cpu_affinity",
        ),
        (
            RealtimeRequest {
                cpu_affinity: Some(vec![0, 2]),
                ..Default::default()
            },
            "cpu_affinity",
        ),
    ];
    for (request, field) in cases {
        match request.validate_against(&online) {
            Err(RealtimeError::InvalidRequest { field: got, .. }) => {
                assert_eq!(got, field, "{request:?}")
            }
            other => panic!("{request:?} gave {other:?}"),
        }
    }
    assert!(full_request().validate_against(&online).is_ok());
    assert!(RealtimeRequest::default().validate_against(&[]).is_ok());
}

#[test]
fn verify_accepts_a_process_that_has_everything_it_asked_for() {
    let verdict = verify(&full_request(), &granted());
    assert!(verdict.ok, "{:?}", verdict.problems);
    assert!(verdict.problems.is_empty());
}

#[test]
fn verify_names_each_thread_and_setting_that_differs() {
    let mut grant = granted();
    grant.threads[1] = thread(43, "writer", Policy::Other, 0, &[0, 1]);
    grant.mlocked = false;
    let verdict = verify(&full_request(), &grant);
    assert!(!verdict.ok);
    assert_eq!(verdict.problems.len(), 3, "{:?}", verdict.problems);
    assert!(verdict.problems[0].contains("thread 43 (writer)"));
    assert!(verdict.problems[0].contains("sched_fifo_priority"));
    assert!(verdict.problems[0].contains("SCHED_OTHER"));
    assert!(verdict.problems[1].contains("thread 43 (writer)"));
    assert!(verdict.problems[1].contains("cpu_affinity"));
    assert!(verdict.problems[2].contains("mlockall"));
    assert!(verdict.problems.iter().all(|p| !p.contains("thread 42")));
}

#[test]
fn verify_flags_a_wrong_fifo_priority() {
    let mut grant = granted();
    grant.threads[0].priority = 10;
    let verdict = verify(&full_request(), &grant);
    assert!(!verdict.ok);
    assert!(verdict.problems[0].contains("thread 42 (rig-emulator)"));
    assert!(verdict.problems[0].contains("SCHED_FIFO/10"));
}

#[test]
fn verify_checks_nothing_that_was_not_asked_for() {
    let mut grant = granted();
    grant.threads[0] = thread(42, "main", Policy::Other, 0, &[0, 1]);
    grant.mlocked = false;
    assert!(verify(&RealtimeRequest::default(), &grant).ok);
}

#[test]
fn require_turns_a_shortfall_into_an_error_and_warn_returns_the_grant() {
    let applied = Applied {
        cpu_affinity: Outcome::Granted,
        sched_fifo_priority: Outcome::Failed("sched_setscheduler: EPERM".to_owned()),
        mlockall: Outcome::NotRequested,
    };
    let verdict = Verdict {
        ok: false,
        problems: vec!["thread 42 (main): sched_fifo_priority: ...".to_owned()],
    };
    match judge(&applied, granted(), verdict.clone(), Enforcement::Require) {
        Err(RealtimeError::NotGranted { pid, problems }) => {
            assert_eq!(pid, 42);
            assert_eq!(problems.len(), 2);
            assert!(problems[0].starts_with("sched_fifo_priority: "));
            assert!(problems[0].contains("EPERM"));
        }
        other => panic!("{other:?}"),
    }
    let grant = judge(&applied, granted(), verdict, Enforcement::Warn).expect("warn runs");
    assert_eq!(grant, granted());
}

#[test]
fn stat_fields_are_read_past_a_comm_with_spaces_and_parentheses() {
    let mut fields: Vec<String> = (3..=52).map(|n| n.to_string()).collect();
    fields[40 - 3] = "80".to_owned();
    fields[41 - 3] = "1".to_owned();
    let text = format!("1234 (a (b) c) {}\n", fields.join(" "));
    let stat = parse_stat(Path::new("stat"), &text).expect("parses");
    assert_eq!(stat.name, "a (b) c");
    assert_eq!(stat.rt_priority, 80);
    assert_eq!(stat.policy, 1);
}

#[test]
fn a_short_stat_is_an_error_naming_the_file_and_the_field() {
    let err = parse_stat(Path::new("/proc/1/task/1/stat"), "1 (x) S 0 0").err();
    let message = err.map(|e| e.to_string()).unwrap_or_default();
    assert!(message.contains("/proc/1/task/1/stat"), "{message}");
    assert!(message.contains("rt_priority"), "{message}");
}

#[test]
fn a_bad_status_field_is_an_error_naming_the_file_and_the_field() {
    let path = Path::new("/proc/7/status");
    let err = status_kb(path, "VmLck:\tlots\n", "VmLck").unwrap_err();
    assert!(err.to_string().contains("/proc/7/status"), "{err}");
    assert!(err.to_string().contains("VmLck"), "{err}");
    let err = status_kb(path, "VmRSS:\t 10 kB\n", "VmLck").unwrap_err();
    assert!(err.to_string().contains("`VmLck`: missing"), "{err}");
    assert_eq!(
        status_kb(path, "VmLck:\t     1234 kB\n", "VmLck").ok(),
        Some(1234)
    );
}

#[test]
fn cpu_lists_parse_and_format_in_the_kernel_format() {
    assert_eq!(parse_cpu_list("0-3,5,7-8\n"), Ok(vec![0, 1, 2, 3, 5, 7, 8]));
    assert_eq!(parse_cpu_list("1"), Ok(vec![1]));
    assert!(parse_cpu_list("").is_err());
    assert!(parse_cpu_list("3-1").is_err());
    assert!(parse_cpu_list("a").is_err());
    assert_eq!(format_cpu_list(&[0, 1, 2, 3, 5, 7, 8]), "0-3,5,7-8");
    assert_eq!(format_cpu_list(&[1]), "1");
}

#[test]
fn mlocked_needs_the_lock_to_cover_the_resident_set() {
    assert!(is_mlocked(70_000, 9_000)); // PROT_NONE reservations count as locked
    assert!(is_mlocked(9_000, 9_100));
    assert!(!is_mlocked(0, 9_000));
    assert!(!is_mlocked(64, 9_000)); // one mlock()ed buffer is not mlockall
}

#[test]
fn a_grant_serializes_small_with_policy_names() {
    let json = serde_json::to_value(granted()).expect("serializes");
    assert_eq!(json["threads"][0]["policy"], "SCHED_FIFO");
    assert_eq!(json["threads"][0]["cpus"], serde_json::json!([1]));
    assert_eq!(json["mlocked"], true);
    let back: ProcessGrant = serde_json::from_value(json).expect("round trip");
    assert_eq!(back, granted());
    assert_eq!(
        granted().to_string(),
        "pid 42: 2 threads SCHED_FIFO/80 on CPUs 1; mlocked (VmLck 9000 kB of VmRSS 8000 kB)"
    );
}

/// How a process-set entry embeds the request: flattened into its table.
/// serde ignores the inner `deny_unknown_fields` under `flatten`, so the
/// entry itself must deny unknown fields for a typo to be caught.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProcessEntry {
    #[allow(dead_code)]
    binary: String,
    #[serde(flatten)]
    realtime: RealtimeRequest,
}

#[test]
fn a_process_entry_flattening_the_request_reads_the_keys_and_refuses_a_typo() {
    let entry: ProcessEntry = toml::from_str(
        "binary = \"rig-emulator\"\ncpu_affinity = [1]\nsched_fifo_priority = 80\nmlockall = true\n",
    )
    .expect("valid entry");
    assert_eq!(entry.realtime, full_request());
    let err = toml::from_str::<ProcessEntry>("binary = \"x\"\ncpu_afinity = [1]\n").unwrap_err();
    assert!(err.to_string().contains("cpu_afinity"), "{err}");
}

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    rt: RealtimeArgs,
}

#[test]
fn realtime_args_give_the_request_and_round_trip_through_to_args() {
    let cli = Cli::try_parse_from([
        "svc",
        "--rt-cpus",
        "1",
        "--rt-fifo-priority",
        "80",
        "--rt-mlockall",
        "--rt-require",
    ])
    .expect("parses");
    assert_eq!(cli.rt.request(), full_request());
    assert_eq!(cli.rt.enforcement(), Enforcement::Require);
    let args = cli.rt.to_args();
    let again = Cli::try_parse_from(std::iter::once("svc".to_owned()).chain(args)).expect("parses");
    assert_eq!(again.rt, cli.rt);
    assert_eq!(
        RealtimeArgs::new(&full_request(), Enforcement::Require),
        cli.rt
    );

    let none = Cli::try_parse_from(["svc"]).expect("parses");
    assert!(none.rt.request().is_empty());
    assert_eq!(none.rt.enforcement(), Enforcement::Warn);
    assert!(none.rt.to_args().is_empty());

    let two = Cli::try_parse_from(["svc", "--rt-cpus", "0,1"]).expect("parses");
    assert_eq!(two.rt.request().cpu_affinity, Some(vec![0, 1]));
}

#[test]
fn realtime_args_refuse_a_priority_outside_1_to_99() {
    for bad in ["0", "100"] {
        let err = Cli::try_parse_from(["svc", "--rt-fifo-priority", bad]).unwrap_err();
        assert!(err.to_string().contains("--rt-fifo-priority"), "{err}");
    }
}
