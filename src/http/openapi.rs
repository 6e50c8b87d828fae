//! The OpenAPI 3.1 document: the service's description, tags and security here, its paths
//! from the route table (`table.rs`, the routes' annotations and the `chs-api` types).
//! `openapi/openapi.json` is this document, committed; a test fails when the two drift
//! apart (regenerate with `cargo run -- openapi > openapi/openapi.json`), and another when
//! a routed path is missing from it.

use super::table::table;
use chs_api::limits::Limits;
use utoipa::OpenApi;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "chs planning service",
        description = "Plans the moves of a robot fleet on a grid while the map is being \
            discovered: incremental D* Lite per agent on a shared exploration map, a learned \
            recurrent policy when crowded or looping, and a shield that resolves conflicts. \
            A controller posts observations and gets the next actions; operators watch over \
            the WebSocket (messages in api/asyncapi.yaml). Errors are RFC 9457 problem \
            documents naming the offending field.",
        license(name = "MIT")
    ),
    components(schemas(chs_api::ClientMessage, chs_api::ServerMessage)),
    modifiers(&Security),
    tags(
        (name = "sessions", description = "Create, list, read and delete sessions"),
        (name = "control", description = "The controller loop: steps, the clock, the WebSocket"),
        (name = "fleet", description = "Fleet and map changes while running"),
        (name = "health", description = "Health, readiness, metrics, this document"),
    )
)]
struct ApiDoc;

/// Optional bearer authentication.
struct Security;

impl utoipa::Modify for Security {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let comps = doc.components.get_or_insert_with(Default::default);
        comps.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The document with the paths (and the schemas they name) of the route table's OpenAPI
/// part, as pretty JSON.
pub(super) fn with_paths(paths: utoipa::openapi::OpenApi) -> String {
    let mut doc = ApiDoc::openapi();
    doc.merge(paths);
    let mut s = doc
        .to_pretty_json()
        .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
    s.push('\n');
    s
}

/// The document as pretty JSON (what `openapi/openapi.json` holds).
pub fn document() -> String {
    with_paths(table(&Limits::default()).split_for_parts().1)
}
