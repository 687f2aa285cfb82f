//! Types and service stubs of `proto/diar/v1/policy.proto` (package `diar.v1`), generated once
//! by the `diar-proto` crate and re-exported here so that `crate::pb::...` paths stay put.

pub use diar_proto::FILE_DESCRIPTOR_SET;
pub use diar_proto::v1::*;
