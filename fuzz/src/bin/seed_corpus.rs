//! Write the seed corpus `fuzz/corpus/TARGET/seed-K` from the committed fixtures:
//! `cargo run --manifest-path fuzz/Cargo.toml --bin seed_corpus` (from the repository root).

fn main() -> std::process::ExitCode {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let fixtures = root.join("../fixtures");
    for (name, _) in vtex::fuzz::TARGETS {
        let dir = root.join("corpus").join(name);
        let written = vtex::fuzz::seeds(&fixtures, name).and_then(|seeds| {
            std::fs::create_dir_all(&dir).map_err(|e| vtex::Error::failure(e))?;
            for (k, s) in seeds.iter().enumerate() {
                vtex::io::write_atomic(&dir.join(format!("seed-{k}")), s)?;
            }
            Ok(seeds.len())
        });
        match written {
            Ok(n) => println!("{name}: {n} seeds"),
            Err(e) => {
                eprintln!("seed_corpus: error: {e}");
                return std::process::ExitCode::from(1);
            }
        }
    }
    std::process::ExitCode::SUCCESS
}
