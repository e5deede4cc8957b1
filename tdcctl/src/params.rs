//! Parameters: `tdcctl get KEY`, `tdcctl set KEY=VALUE`.

use api::client::param;
use api::{ParamRequest, ParamResponse};
use hal::ipc::IpcConfig;

use crate::Cli;

/// `tdcctl get KEY`: the effective value of a preset key.
pub fn get(cli: &Cli, config: &IpcConfig, key: &str) -> Result<u8, String> {
    let r = param(config, ParamRequest::GET, key)?;
    Ok(print_param(&r, cli.json))
}

/// `tdcctl set KEY=VALUE`: validated as `--set`, applied at a cycle boundary.
pub fn set(cli: &Cli, config: &IpcConfig, assignment: &str) -> Result<u8, String> {
    let r = param(config, ParamRequest::SET, assignment)?;
    Ok(print_param(&r, cli.json))
}

/// Prints a parameter answer; 0 if taken, 1 if refused.
pub fn print_param(r: &ParamResponse, as_json: bool) -> u8 {
    let ok = r.result == ParamResponse::OK;
    #[allow(clippy::print_stdout)]
    if as_json {
        println!(
            "{}",
            serde_json::json!({"result": if ok { "ok" } else { "refused" },
                "cycle": r.cycle, "text": r.text()})
        );
    } else if ok {
        println!("{} (cycle {})", r.text(), r.cycle);
    }
    if ok {
        0
    } else {
        if !as_json {
            eprintln!("refused: {}", r.text());
        }
        1
    }
}
