// The one build-info recipe of the project's binaries (controller, plant-sim, tdcctl,
// ecat-drive), included by each package's build.rs: `TDC_COMMIT`, the commit the binary
// was built from (`git rev-parse --short=12 HEAD`, or `unknown` outside a git checkout),
// and `TDC_VERSION`, what `--version` prints after the binary's name:
// `<package version> (commit <commit>)`.

fn main() {
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .filter(|c| !c.is_empty())
        .unwrap_or_else(|| "unknown".to_owned());
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    println!("cargo:rustc-env=TDC_COMMIT={commit}");
    println!("cargo:rustc-env=TDC_VERSION={version} (commit {commit})");
    // Rerun when HEAD moves (a commit, a checkout), not on every build.
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../build/commit.rs");
    for path in ["../.git/HEAD", "../.git/logs/HEAD"] {
        if std::path::Path::new(path).exists() {
            println!("cargo:rerun-if-changed={path}");
        }
    }
}
