//! rmw_zenoh
