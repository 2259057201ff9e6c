//! Every shipped experiment configuration parses and builds a valid model config.

use std::path::Path;

/// Loads every `.toml` of `dir`; a config's name is its file stem with `prefix` before it.
fn load_all(dir: &Path, prefix: &str) -> usize {
    let mut seen = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let cfg = chi_train::config::TrainConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                format!("{prefix}{}", path.file_stem().unwrap().to_str().unwrap()),
                cfg.name,
                "{}: name matches the file",
                path.display()
            );
            seen += 1;
        }
    }
    seen
}

#[test]
fn every_experiment_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
    let seen = load_all(&dir, "");
    assert!(seen >= 7, "{seen} configs");
    let cpu = load_all(&dir.join("cpu"), "cpu-");
    assert!(cpu >= 7, "{cpu} CPU-scale configs");
    assert_eq!(load_all(&dir.join("wide"), "wide-"), 4);
    assert_eq!(load_all(&dir.join("stereo"), "stereo-"), 83);
}
