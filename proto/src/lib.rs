//! # diar-proto — the Rust code of the DIAR gRPC contract
//!
//! `proto/diar/v1/policy.proto` (package `diar.v1`) compiled once, by this crate's build script
//! (pure-Rust `protox`, no system `protoc`), for every Rust crate of the workspace: `diar-server`
//! re-exports it as `diar_server::pb`, `diar-client` as `diar_client::pb`.
//!
//! * [`v1`]: the messages and enums; the tonic clients `policy_service_client` and
//!   `admin_service_client` (feature `client`); the service traits and routers
//!   `policy_service_server` and `admin_service_server` (feature `server`). Both features are on
//!   by default.
//! * [`FILE_DESCRIPTOR_SET`]: the encoded `FileDescriptorSet` of the proto, for tonic-reflection.
//!
//! The Python stubs (`client/python/src/diar_sim/proto`) are generated from the same `.proto` by
//! `client/python/scripts/gen_stubs.sh`, not by this crate.

#![warn(missing_docs)]

/// Package `diar.v1`: messages, enums and the stubs of `PolicyService` and `AdminService`.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("diar.v1");
}

/// Encoded `FileDescriptorSet` of `diar/v1/policy.proto`, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("diar_descriptor");

#[cfg(test)]
mod tests {
    use prost::Message;
    use prost_types::FileDescriptorSet;

    use super::*;

    fn descriptor() -> FileDescriptorSet {
        FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).unwrap()
    }

    #[test]
    fn descriptor_set_describes_both_services() {
        let fds = descriptor();
        let file = fds.file.iter().find(|f| f.name() == "diar/v1/policy.proto").expect("policy.proto in the set");
        assert_eq!(file.package(), "diar.v1");
        let methods = |service: &str| -> Vec<String> {
            let s = file.service.iter().find(|s| s.name() == service).unwrap_or_else(|| panic!("no {service}"));
            s.method.iter().map(|m| m.name().to_string()).collect()
        };
        let policy = methods("PolicyService");
        for m in ["ListModels", "GetModel", "StartEpisode", "Act", "ActBatch", "StreamEpisode", "GetEpisode", "EndEpisode", "Plan"] {
            assert!(policy.iter().any(|p| p == m), "PolicyService lacks {m}: {policy:?}");
        }
        assert_eq!(methods("AdminService"), ["ReloadModels"]);
    }

    #[test]
    fn messages_round_trip_through_the_wire_format() {
        let req = v1::ActRequest { episode_id: "ep-1".into(), observation: vec![0.5, -1.0, 2.25], step: Some(7) };
        let back = v1::ActRequest::decode(req.encode_to_vec().as_slice()).unwrap();
        assert_eq!(back, req);
        // Unset optional fields stay unset; enums decode from their wire values.
        let none = v1::ActRequest::decode(v1::ActRequest { step: None, ..req }.encode_to_vec().as_slice()).unwrap();
        assert_eq!(none.step, None);
        assert_eq!(v1::ReplanReason::try_from(v1::ReplanReason::Revaluation as i32), Ok(v1::ReplanReason::Revaluation));
        assert!(v1::ActRequest::decode(&[0xff, 0xff, 0xff][..]).is_err());
    }

    /// The names the routers serve under are the ones reflection advertises.
    #[cfg(feature = "server")]
    #[test]
    fn server_stubs_serve_the_described_services() {
        let fds = descriptor();
        let described: Vec<String> = fds
            .file
            .iter()
            .flat_map(|f| f.service.iter().map(move |s| format!("{}.{}", f.package(), s.name())))
            .collect();
        for name in [v1::policy_service_server::SERVICE_NAME, v1::admin_service_server::SERVICE_NAME] {
            assert!(described.iter().any(|d| d == name), "{name} not in {described:?}");
        }
    }
}
