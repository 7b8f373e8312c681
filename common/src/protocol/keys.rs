//! The Zenoh key expressions of a deployment, under one namespace.

/// The default key-expression prefix. Tests and multi-tenant clusters use another one.
pub const DEFAULT_NAMESPACE: &str = "foresight";

/// Checks an id used as one chunk of a key expression (actor ids, service instance names):
/// non-empty, ASCII letters, digits, `-`, `_` and `.` only.
pub fn validate_key_chunk(what: &str, value: &str) -> Result<(), String> {
    if value.is_empty() {
        return Err(format!("{what} is empty; give it a name like `actor-0`"));
    }
    if let Some(c) = value
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        return Err(format!(
            "{what} `{value}` contains `{c}`; use only ASCII letters, digits, `-`, `_` and `.` \
             (it becomes part of a Zenoh key expression)"
        ));
    }
    Ok(())
}

/// The selector parameter of [`Keys::weights_newer_than`].
pub const WEIGHTS_AFTER_PARAMETER: &str = "after";

/// The key expressions of one deployment, all under `namespace` (default `foresight`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    pub namespace: String,
}

impl Default for Keys {
    fn default() -> Self {
        Keys::new(DEFAULT_NAMESPACE).expect("the default namespace is valid")
    }
}

impl Keys {
    /// `namespace` may have several `/`-separated chunks; each must pass [`validate_key_chunk`].
    pub fn new(namespace: &str) -> Result<Self, String> {
        for chunk in namespace.split('/') {
            validate_key_chunk("namespace chunk", chunk)
                .map_err(|e| format!("namespace `{namespace}`: {e}"))?;
        }
        Ok(Keys {
            namespace: namespace.to_string(),
        })
    }

    /// `<ns>/episodes/raw/<actor>`: raw episodes from one actor.
    pub fn raw_episode(&self, actor_id: &str) -> String {
        format!("{}/episodes/raw/{actor_id}", self.namespace)
    }
    /// `<ns>/episodes/raw/*`: what the labeler subscribes to.
    pub fn raw_episodes_all(&self) -> String {
        format!("{}/episodes/raw/*", self.namespace)
    }
    /// `<ns>/episodes/labeled/<actor>`: labeled episodes of one actor's episodes.
    pub fn labeled_episode(&self, actor_id: &str) -> String {
        format!("{}/episodes/labeled/{actor_id}", self.namespace)
    }
    /// `<ns>/episodes/labeled/*`: what the learner subscribes to.
    pub fn labeled_episodes_all(&self) -> String {
        format!("{}/episodes/labeled/*", self.namespace)
    }
    /// `<ns>/ack/<actor>`: acks for one actor's episodes.
    pub fn ack(&self, actor_id: &str) -> String {
        format!("{}/ack/{actor_id}", self.namespace)
    }
    /// `<ns>/weights/latest`: every new weights version is put here; the learner's queryable
    /// answers a get on it with the newest version.
    pub fn weights_latest(&self) -> String {
        format!("{}/weights/latest", self.namespace)
    }
    /// `<ns>/weights/latest?after=<version>`: a get here returns the newest version only when it
    /// is newer than `version` (nothing otherwise): how an actor polls for a publication it
    /// may have missed.
    pub fn weights_newer_than(&self, version: u64) -> String {
        format!(
            "{}?{WEIGHTS_AFTER_PARAMETER}={version}",
            self.weights_latest()
        )
    }
    /// `<ns>/weights/v/<version>`: a get here returns that version, if the learner keeps it.
    pub fn weights_version(&self, version: u64) -> String {
        format!("{}/weights/v/{version}", self.namespace)
    }
    /// `<ns>/weights/**`: what the learner's queryable is declared on.
    pub fn weights_all(&self) -> String {
        format!("{}/weights/**", self.namespace)
    }
    /// `<ns>/status/<service>/<instance>`: periodic [`StatusMsg`].
    pub fn status(&self, service: &str, instance: &str) -> String {
        format!("{}/status/{service}/{instance}", self.namespace)
    }
    /// `<ns>/status/**`.
    pub fn status_all(&self) -> String {
        format!("{}/status/**", self.namespace)
    }
    /// `<ns>/alive/<service>/<instance>`: the liveliness token a service holds while it runs.
    pub fn alive(&self, service: &str, instance: &str) -> String {
        format!("{}/alive/{service}/{instance}", self.namespace)
    }
    /// `<ns>/alive/<service>/*`: liveliness of every instance of a service.
    pub fn alive_service(&self, service: &str) -> String {
        format!("{}/alive/{service}/*", self.namespace)
    }
    /// `<ns>/alive/**`.
    pub fn alive_all(&self) -> String {
        format!("{}/alive/**", self.namespace)
    }

    /// The version asked for by a get on a weights key: `None` for `latest`, `Some(v)` for
    /// `v/<v>`; an error names the key when it is neither.
    pub fn parse_weights_query(&self, key: &str) -> Result<Option<u64>, String> {
        let prefix = format!("{}/weights/", self.namespace);
        let rest = key.strip_prefix(&prefix).ok_or_else(|| {
            format!("`{key}` is not a weights key (expected `{prefix}latest` or `{prefix}v/<n>`)")
        })?;
        if rest == "latest" {
            return Ok(None);
        }
        rest.strip_prefix("v/")
            .and_then(|v| v.parse::<u64>().ok())
            .map(Some)
            .ok_or_else(|| {
                format!(
                    "`{key}` is not a weights key (expected `{prefix}latest` or `{prefix}v/<n>`)"
                )
            })
    }

    /// The actor id in a raw or labeled episode key, or in an ack key.
    pub fn actor_of_key<'a>(&self, key: &'a str) -> Option<&'a str> {
        let rest = key
            .strip_prefix(self.namespace.as_str())?
            .strip_prefix('/')?;
        let id = rest
            .strip_prefix("episodes/raw/")
            .or_else(|| rest.strip_prefix("episodes/labeled/"))
            .or_else(|| rest.strip_prefix("ack/"))?;
        (!id.is_empty() && !id.contains('/')).then_some(id)
    }
}
