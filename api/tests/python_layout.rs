//! The Python client's `ctypes` mirrors (`clients/python/tdc_client.py`) have the Rust
//! layouts: per type the size, the alignment, and every field's name and offset in
//! order (and, with the iceoryx2 feature, the type name the services are matched by).
//! Moving, adding, renaming or resizing a field on either side fails here.

use std::mem::{align_of, offset_of, size_of};
use std::process::Command;

use api::{GoalRequest, GoalResponse, JointState, StateSample, WireWaypoint};

/// A type's layout: size, alignment, fields (name, offset) in order.
#[derive(Debug, PartialEq)]
struct Layout {
    size: usize,
    align: usize,
    fields: Vec<(String, usize)>,
}

fn layout<T>(fields: &[(&str, usize)]) -> Layout {
    Layout {
        size: size_of::<T>(),
        align: align_of::<T>(),
        fields: fields.iter().map(|&(n, o)| (n.to_owned(), o)).collect(),
    }
}

macro_rules! fields {
    ($t:ty: $($f:ident),+ $(,)?) => {
        layout::<$t>(&[$((stringify!($f), offset_of!($t, $f))),+])
    };
}

fn rust_layouts() -> Vec<(&'static str, Layout)> {
    vec![
        (
            "JointState",
            fields!(JointState: reference, position, velocity, error, command, tde, eps_hat, name),
        ),
        (
            "StateSample",
            fields!(StateSample: seq, cycle, t_s, state, axes, faults, status, wake_latency_ns,
                compute_ns, exchange_ns, overruns, joint),
        ),
        (
            "WireWaypoint",
            fields!(WireWaypoint: t_s, has, reserved, pos, vel, acc),
        ),
        (
            "GoalRequest",
            fields!(GoalRequest: kind, count, goal, axes, part, parts, reserved, waypoints),
        ),
        (
            "GoalResponse",
            fields!(GoalResponse: goal, result, reserved, cycle, reason),
        ),
    ]
}

/// Prints, per type, `name size align type_name field:offset…` from the Python module.
const PROBE: &str = r#"
import ctypes, sys
sys.path.insert(0, sys.argv[1])
import tdc_client as t
for name in sys.argv[2:]:
    c = getattr(t, name)
    tn = c.type_name() if hasattr(c, "type_name") else "-"
    fields = " ".join(f"{f}:{getattr(c, f).offset}" for f, _ in c._fields_)
    print(name, ctypes.sizeof(c), ctypes.alignment(c), tn, fields)
"#;

#[cfg(feature = "iceoryx2")]
fn rust_type_name(name: &str) -> String {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: type_name only returns the derive's constant string.
    let tn = unsafe {
        match name {
            "StateSample" => StateSample::type_name(),
            "GoalRequest" => GoalRequest::type_name(),
            "GoalResponse" => GoalResponse::type_name(),
            _ => "-",
        }
    };
    tn.to_owned()
}

/// Without the iceoryx2 feature the messages have no type name to compare.
#[cfg(not(feature = "iceoryx2"))]
fn rust_type_name(_: &str) -> String {
    String::new()
}

#[test]
fn the_python_client_mirrors_every_field_of_the_rust_layouts() {
    let client = concat!(env!("CARGO_MANIFEST_DIR"), "/../clients/python");
    let rust = rust_layouts();
    let names: Vec<&str> = rust.iter().map(|(n, _)| *n).collect();
    let out = match Command::new("python3")
        .arg("-c")
        .arg(PROBE)
        .arg(client)
        .args(&names)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            // No interpreter: nothing to compare against (the Python client cannot run
            // here either).
            eprintln!("skipped: python3 cannot be started ({e})");
            return;
        }
    };
    assert!(
        out.status.success(),
        "python3 failed on {client}/tdc_client.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).expect("UTF-8");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), rust.len(), "{text}");
    for (line, (name, want)) in lines.iter().zip(&rust) {
        let mut w = line.split_whitespace();
        assert_eq!(w.next(), Some(*name));
        let size: usize = w.next().and_then(|x| x.parse().ok()).expect("size");
        let align: usize = w.next().and_then(|x| x.parse().ok()).expect("align");
        let type_name = w.next().expect("type name");
        let fields = w
            .map(|f| {
                let (n, o) = f.split_once(':').expect("field:offset");
                (n.to_owned(), o.parse().expect("offset"))
            })
            .collect();
        let got = Layout {
            size,
            align,
            fields,
        };
        assert_eq!(&got, want, "{name}: Python (left) and Rust (right) differ");
        let rust_name = rust_type_name(name);
        if type_name != "-" && !rust_name.is_empty() {
            assert_eq!(type_name, rust_name, "{name}: the iceoryx2 type name");
        }
    }
}
