//! Build info for `--version` and the logs: the project's one recipe.
include!("../build/commit.rs");
