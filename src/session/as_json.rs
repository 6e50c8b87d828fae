//! A simulated world's state inside a bincode snapshot, carried as JSON bytes.
//!
//! Exists because `sim::EnvState` has a field that is left out when it has its default
//! (`skip_serializing_if`) and an internally tagged enum (`TaskStream`): bincode, which
//! the snapshots use, can do neither (a snapshot of a simulated session was written and
//! then failed to decode with "Bincode does not support deserialize_any", so that session
//! could not be recovered). JSON can, so the world's state goes through JSON, as bytes.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

pub fn serialize<T: Serialize, S: Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    serde_json::to_vec(v)
        .map_err(serde::ser::Error::custom)?
        .serialize(s)
}

pub fn deserialize<'de, T: serde::de::DeserializeOwned, D: Deserializer<'de>>(
    d: D,
) -> Result<T, D::Error> {
    let bytes = Vec::<u8>::deserialize(d)?;
    serde_json::from_slice(&bytes).map_err(serde::de::Error::custom)
}

#[cfg(test)]
mod tests {
    use crate::session::Session;
    use std::sync::Arc;

    /// The durability test's simulated session: its snapshot decodes and restores.
    #[test]
    fn a_simulated_session_snapshot_round_trips_through_bincode() {
        let req: chs_api::CreateSession = serde_json::from_value(serde_json::json!({
            "world": "simulated", "map": {"kind": "generate", "generator": "random",
            "width": 12, "height": 12, "density": 0.2, "seed": 3},
            "random_agents": {"count": 4, "seed": 3},
            "config": {"on_target": "restart", "max_steps": 0}}))
        .unwrap();
        let net = Arc::new(crate::learned::FixedNet::shipped_shape());
        let limits = chs_api::limits::Limits::default();
        let mut s = Session::create(req.clone(), net.clone(), &limits, None).unwrap();
        for _ in 0..5 {
            s.tick().unwrap();
        }
        let bytes = bincode::serialize(&s.snapshot_state()).unwrap();
        let mut back = Session::create_as(req, net, &limits, None, s.id, s.created_at).unwrap();
        back.restore(bincode::deserialize(&bytes).unwrap()).unwrap();
        assert_eq!(s.state().session, back.state().session);
    }
}
