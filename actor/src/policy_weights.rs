//! The actor's [`WeightsDecoder`] for the policy: a weights message's payload decoded and
//! validated by the policy crate's codec ([`foresight_policy::wire`]) against this actor's
//! environment interface, whose hash is the model-config hash the actor accepts.

use crate::weights::WeightsDecoder;
use foresight_common::protocol::WeightsMsg;
use foresight_policy::Policy;
use foresight_policy::wire::{Interface, decode_payload};

/// The actor's decoder.
pub struct PolicyDecoder {
    pub interface: Interface,
}

impl WeightsDecoder for PolicyDecoder {
    type Model = Policy;

    fn model_config_hash(&self) -> String {
        self.interface.hash()
    }

    fn decode(&self, msg: &WeightsMsg) -> Result<Policy, String> {
        decode_payload(&msg.payload, &self.interface).map_err(|e| e.to_string())
    }
}
