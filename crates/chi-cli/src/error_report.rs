//! The one-line message of a failed command: an error and its causes, each said once.

/// `outer: cause: cause ...`, leaving out a cause whose text the message already holds (most
/// of chi's errors embed their source in their own text, e.g. `path: io error`).
pub fn message(error: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in error.chain() {
        let part = cause.to_string();
        if text.contains(part.trim()) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("config.toml: {source}")]
    struct Embeds {
        source: std::io::Error,
    }

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated_and_a_new_one_is_kept() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let err = anyhow::Error::new(Embeds { source: io() });
        assert_eq!(message(&err), "config.toml: no such file");
        let err = anyhow::Error::new(io()).context("reading the scene");
        assert_eq!(message(&err), "reading the scene: no such file");
    }
}
