//! The OpenAPI 3.1 document: the service's description, tags and security here, its paths
//! from the route table (`table.rs`, the routes' annotations and the `chs-api` types).
//! `openapi/openapi.json` is this document, committed; a test fails when the two drift
//! apart (regenerate with `cargo run -- openapi > openapi/openapi.json`), and another when
//! a routed path is missing from it.
//!
//! The create answer (`201` of `POST /v1/sessions`) links to every operation with an `{id}`
//! path parameter ([`link_sessions`]): the new session's id fills `{id}` (and its first
//! agent's id `{agent}`), so that a stateful client, such as schemathesis, reaches the
//! session routes with real sessions instead of guessed ids. The links are made from the
//! paths, so a session route added to the table gets its link without another line.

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
    close_map_variants(&mut doc);
    link_sessions(&mut doc);
    let mut s = doc
        .to_pretty_json()
        .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
    s.push('\n');
    s
}

/// Makes `MapSource`'s variants say what the server takes: no field beyond their own
/// (`deny_unknown_fields`; utoipa marks the struct schemas so, not the tagged variants), and
/// the `generate` variant as one object (utoipa writes `allOf` of `GeneratorSpec`, which
/// allows no other field, and `kind`: no map satisfied both, so a client generating from
/// the document could never ask for a generated map, and schemathesis made no session).
fn close_map_variants(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::schema::{AdditionalProperties, Schema};
    use utoipa::openapi::RefOr;
    let Some(comps) = doc.components.as_mut() else {
        return;
    };
    let generator = match comps.schemas.get("GeneratorSpec") {
        Some(RefOr::T(Schema::Object(o))) => o.clone(),
        _ => return,
    };
    let Some(RefOr::T(Schema::OneOf(variants))) = comps.schemas.get_mut("MapSource") else {
        return;
    };
    let closed = || Some(Box::new(AdditionalProperties::FreeForm(false)));
    for variant in variants.items.iter_mut() {
        match variant {
            RefOr::T(Schema::Object(o)) => o.additional_properties = closed(),
            RefOr::T(Schema::AllOf(all)) => {
                let kind = all.items.iter().find_map(|item| match item {
                    RefOr::T(Schema::Object(o)) if o.properties.contains_key("kind") => {
                        Some(o.clone())
                    }
                    _ => None,
                });
                if let Some(kind) = kind {
                    let mut merged = generator.clone();
                    merged.properties.extend(kind.properties);
                    merged.required.extend(kind.required);
                    merged.description = all.description.clone();
                    merged.additional_properties = closed();
                    *variant = RefOr::T(Schema::Object(merged));
                }
            }
            _ => {}
        }
    }
}

/// The operation whose answer links to the session routes, and that answer's status.
pub const CREATE: (&str, &str) = ("/v1/sessions", "201");

/// Adds to the create answer ([`CREATE`]) a link to every operation that has an `{id}` path
/// parameter, named by its `operationId`: `{id}` is the new session's id
/// (`$response.body#/session/id`), `{agent}`, where the operation has one, its first
/// agent's (`$response.body#/agents/0/id`).
///
/// Written as JSON under the response's `links` key (through its extensions, which are
/// flattened into it), not as utoipa's `Link`: utoipa 5.5 serializes a link's
/// `operationId` as `operation_id`, which no OpenAPI reader knows.
fn link_sessions(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::path::{Operation, ParameterIn};
    use utoipa::openapi::RefOr;
    let path_params = |op: &Operation| -> Vec<String> {
        op.parameters
            .iter()
            .flatten()
            .filter(|p| p.parameter_in == ParameterIn::Path)
            .map(|p| p.name.clone())
            .collect()
    };
    let mut links = serde_json::Map::new();
    for item in doc.paths.paths.values() {
        let ops = [
            &item.get,
            &item.put,
            &item.post,
            &item.delete,
            &item.options,
            &item.head,
            &item.patch,
            &item.trace,
        ];
        for op in ops.into_iter().flatten() {
            let params = path_params(op);
            let Some(id) = op.operation_id.clone() else {
                continue;
            };
            if !params.iter().any(|p| p == "id") {
                continue;
            }
            let mut parameters = serde_json::json!({"path.id": "$response.body#/session/id"});
            let mut description = "The new session's id as `{id}`".to_string();
            if params.iter().any(|p| p == "agent") {
                parameters["path.agent"] = "$response.body#/agents/0/id".into();
                description.push_str(", its first agent's as `{agent}`");
            }
            let link = serde_json::json!({
                "operationId": id,
                "parameters": parameters,
                "description": description,
            });
            links.insert(id, link);
        }
    }
    let create = doc
        .paths
        .paths
        .get_mut(CREATE.0)
        .and_then(|item| item.post.as_mut())
        .and_then(|op| op.responses.responses.get_mut(CREATE.1));
    if let Some(RefOr::T(created)) = create {
        created
            .extensions
            .get_or_insert_with(Default::default)
            .insert("links".into(), serde_json::Value::Object(links));
    }
}

/// The document as pretty JSON (what `openapi/openapi.json` holds).
pub fn document() -> String {
    with_paths(table(&Limits::default()).split_for_parts().1)
}
