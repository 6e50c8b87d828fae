//! The OpenAPI 3.1 document, generated from the routes' annotations and the `chs-api`
//! types. `openapi/openapi.json` is this document, committed; a test fails when the two
//! drift apart (regenerate with `cargo run -- openapi > openapi/openapi.json`).

use super::{routes, ws};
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
    paths(
        routes::healthz,
        routes::readyz,
        routes::prometheus,
        routes::openapi_json,
        routes::limits,
        routes::create_session,
        routes::list_sessions,
        routes::get_session,
        routes::delete_session,
        routes::step,
        routes::add_agents,
        routes::remove_agent,
        routes::set_goal,
        routes::update_cells,
        routes::set_clock,
        routes::get_map,
        routes::session_metrics,
        ws::upgrade,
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

/// The document as pretty JSON (what `openapi/openapi.json` holds).
pub fn document() -> String {
    let mut s = ApiDoc::openapi()
        .to_pretty_json()
        .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
    s.push('\n');
    s
}
