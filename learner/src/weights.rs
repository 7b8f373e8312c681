//! Publishing weight versions: each new version is put on `<ns>/weights/latest`, and a
//! queryable on `<ns>/weights/**` answers `latest` (an actor that joins late gets it at once)
//! and `v/<n>` for the last `keep` versions; `latest?after=<n>` answers only a version newer
//! than n (the actors poll it, so a publication lost on the way is made up within seconds).

use foresight_common::protocol::{Keys, WeightsMsg, WireMessage};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// The learner's weights publisher.
pub struct WeightsPublisher {
    session: zenoh::Session,
    keys: Keys,
    keep: usize,
    versions: Arc<Mutex<BTreeMap<u64, Arc<Vec<u8>>>>>,
    _queryable: zenoh::query::Queryable<()>,
}

impl WeightsPublisher {
    /// Declares the queryable; keeps the `keep` newest versions (at least 1) for queries.
    pub fn start(session: &zenoh::Session, keys: &Keys, keep: usize) -> anyhow::Result<Self> {
        use zenoh::Wait;
        let versions: Arc<Mutex<BTreeMap<u64, Arc<Vec<u8>>>>> = Arc::default();
        let queryable = {
            let versions = versions.clone();
            let keys = keys.clone();
            session
                .declare_queryable(keys.weights_all())
                .callback(move |query| {
                    let key = query.key_expr().as_str().to_string();
                    // `latest?after=N`, an actor's catch-up poll, is answered only with a newer
                    // version, so polling costs a few bytes until one exists.
                    let after: Option<u64> = query
                        .parameters()
                        .get(foresight_common::protocol::WEIGHTS_AFTER_PARAMETER)
                        .and_then(|v| v.parse().ok());
                    let found = match keys.parse_weights_query(&key) {
                        Ok(None) => versions
                            .lock()
                            .expect("weights lock")
                            .last_key_value()
                            .filter(|(v, _)| after.is_none_or(|a| **v > a))
                            .map(|(_, b)| b.clone()),
                        Ok(Some(v)) => versions.lock().expect("weights lock").get(&v).cloned(),
                        Err(e) => {
                            tracing::debug!("weights query: {e}");
                            None
                        }
                    };
                    if let Some(bytes) = found
                        && let Err(e) = query.reply(&key, bytes.as_slice().to_vec()).wait()
                    {
                        tracing::warn!("cannot answer weights query on {key}: {e}");
                    }
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot declare the weights queryable: {e}"))?
        };
        Ok(WeightsPublisher {
            session: session.clone(),
            keys: keys.clone(),
            keep: keep.max(1),
            versions,
            _queryable: queryable,
        })
    }

    /// Makes `msg` the latest version and publishes it. Versions must increase.
    pub fn publish(&self, msg: &WeightsMsg) -> anyhow::Result<()> {
        use zenoh::Wait;
        let bytes = Arc::new(msg.encode());
        {
            let mut v = self.versions.lock().expect("weights lock");
            if let Some((&last, _)) = v.last_key_value()
                && msg.version <= last
            {
                anyhow::bail!(
                    "weights version {} is not newer than the published {last}; versions must increase",
                    msg.version
                );
            }
            v.insert(msg.version, bytes.clone());
            while v.len() > self.keep {
                v.pop_first();
            }
        }
        self.session
            .put(self.keys.weights_latest(), bytes.as_slice().to_vec())
            .congestion_control(foresight_common::config::DATA_CONGESTION)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot publish weights version {}: {e}", msg.version))
    }

    /// The newest published version.
    pub fn latest_version(&self) -> Option<u64> {
        self.versions
            .lock()
            .expect("weights lock")
            .last_key_value()
            .map(|(&v, _)| v)
    }
}
