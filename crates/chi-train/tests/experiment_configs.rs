//! Every shipped experiment configuration parses and builds a valid model config.

#[test]
fn every_experiment_config_loads() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let cfg = chi_train::config::TrainConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                path.file_stem().unwrap().to_str().unwrap(),
                cfg.name,
                "{}: name matches the file",
                path.display()
            );
            seen += 1;
        }
    }
    assert!(seen >= 7, "{seen} configs");
}
