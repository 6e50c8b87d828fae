//! The route table against the committed document: every path the router serves, with
//! each of its methods, is in `openapi/openapi.json` (the viewer's pages excepted, see
//! [`pages`]); every route the table declares is really served; and no route is added
//! beside the table, where it would be served without being documented.

use super::router::router;
use super::state::AppState;
use super::table::{pages, table};
use crate::learned::FixedNet;
use crate::session::registry::Registry;
use axum::body::Body;
use axum::http::{Method, Request, StatusCode};
use chs_api::limits::Limits;
use serde_json::Value;
use std::path::Path;
use std::sync::Arc;
use tower::ServiceExt;

const METHODS: [&str; 8] = [
    "get", "put", "post", "delete", "options", "head", "patch", "trace",
];

/// `(path, method)` of every operation of an OpenAPI document.
fn operations(doc: &Value) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for (path, item) in doc["paths"].as_object().expect("a document with paths") {
        for m in METHODS {
            if item.get(m).is_some() {
                out.push((path.clone(), m.to_string()));
            }
        }
    }
    out
}

/// The routes the table declares for the document, `(path, method)`.
fn declared() -> Vec<(String, String)> {
    let doc = table(&Limits::default()).split_for_parts().1;
    operations(&serde_json::to_value(doc).expect("the document encodes"))
}

fn committed() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json");
    let text = std::fs::read_to_string(&path).expect("openapi/openapi.json is committed");
    serde_json::from_str(&text).expect("openapi/openapi.json is JSON")
}

/// Whether the router serves `method path` (`{param}`s filled in): anything but the
/// fallback's 404 (`no route ...`) and 405.
async fn served(app: &axum::Router, method: &str, path: &str) -> bool {
    let uri: String = path
        .split('/')
        .map(|seg| match seg.starts_with('{') {
            true => "0b3a7c9e-2f4d-4c1a-9e8b-5d6f7a8b9c0d",
            false => seg,
        })
        .collect::<Vec<_>>()
        .join("/");
    let method = Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
    let req = Request::builder()
        .method(method)
        .uri(&uri)
        .body(Body::empty())
        .unwrap();
    let res = app.clone().oneshot(req).await.unwrap();
    let status = res.status();
    let body = axum::body::to_bytes(res.into_body(), usize::MAX)
        .await
        .unwrap();
    let text = String::from_utf8_lossy(&body);
    status != StatusCode::METHOD_NOT_ALLOWED
        && !(status == StatusCode::NOT_FOUND && text.contains("no route "))
}

#[test]
fn every_routed_path_is_in_the_committed_document() {
    let documented = operations(&committed());
    let missing: Vec<String> = declared()
        .into_iter()
        .filter(|op| !documented.contains(op))
        .map(|(path, m)| format!("{} {path}", m.to_uppercase()))
        .collect();
    assert!(
        missing.is_empty(),
        "routed but missing from openapi/openapi.json: {}; regenerate it with \
         `cargo run -- openapi > openapi/openapi.json`",
        missing.join(", ")
    );
    // The viewer's pages are the only routes left out, on purpose.
    for (page, _) in pages() {
        assert!(
            !documented.iter().any(|(p, _)| p == page),
            "{page} is a viewer page: documented, it should be declared with routes!()"
        );
    }
}

#[tokio::test]
async fn every_declared_route_is_served() {
    let registry = Registry::new(Arc::new(FixedNet::shipped_shape()), Limits::default());
    let app = router(AppState::new(registry, Vec::new(), "fixed".into()));
    let pages = pages().map(|(p, _)| (p.to_string(), "get".to_string()));
    let routes: Vec<(String, String)> = declared().into_iter().chain(pages).collect();
    assert!(routes.len() >= 20, "only {} routes", routes.len());
    for (path, m) in &routes {
        assert!(
            served(&app, m, path).await,
            "{m} {path} is declared, not served"
        );
    }
    // And the probe tells an unrouted path or method apart.
    assert!(!served(&app, "get", "/v1/nothing").await);
    assert!(!served(&app, "patch", "/v1/limits").await);
}

#[test]
fn no_route_is_added_beside_the_table() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/http");
    let adders = [
        ".route(",
        ".route_service(",
        ".nest(",
        ".nest_service(",
        "Router::new(",
    ];
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if !name.ends_with(".rs") || name.ends_with("tests.rs") {
            continue;
        }
        let code: String = std::fs::read_to_string(&path)
            .unwrap()
            .lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        let found: usize = adders
            .iter()
            .map(|a| code.matches(a).count())
            .sum::<usize>()
            - code.matches("OpenApiRouter::new(").count();
        // The table adds the viewer's pages with one `.route(` (a loop over `pages()`).
        let allowed = usize::from(name == "table.rs");
        assert_eq!(
            found, allowed,
            "src/http/{name} adds routes outside the table's routes!(): they would be served \
             without being documented"
        );
    }
}

/// The path parameters of an operation of the document.
fn path_params(op: &Value) -> Vec<String> {
    op["parameters"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|p| p["in"] == "path")
        .filter_map(|p| p["name"].as_str().map(str::to_string))
        .collect()
}

/// A link parameter's `$response.body#...` expression evaluated on a response body.
fn resolve(expr: &Value, body: &Value) -> String {
    let pointer = expr
        .as_str()
        .and_then(|e| e.strip_prefix("$response.body#"))
        .unwrap_or_else(|| panic!("{expr} is not a body expression"));
    let v = body
        .pointer(pointer)
        .unwrap_or_else(|| panic!("{pointer} is not in the create answer {body}"));
    v.as_str().map(str::to_string).unwrap_or(v.to_string())
}

/// A stateful client (schemathesis) reaches the session routes only through links: every
/// operation with an `{id}` path parameter is linked from the create answer, and every link
/// leads to a real session (each one followed on a new session is not a 404).
#[tokio::test]
async fn every_session_operation_is_linked_from_the_create_answer() {
    let doc = committed();
    let (create_path, created) = super::openapi::CREATE;
    let links = doc["paths"][create_path]["post"]["responses"][created]["links"]
        .as_object()
        .cloned()
        .unwrap_or_default();
    let mut targets = Vec::new();
    for (path, m) in operations(&doc) {
        let op = &doc["paths"][&path][&m];
        let params = path_params(op);
        if !params.iter().any(|p| p == "id") {
            continue;
        }
        let op_id = op["operationId"].as_str().expect("an operationId");
        let link = links
            .values()
            .find(|l| l["operationId"] == op_id)
            .unwrap_or_else(|| {
                panic!(
                    "{} {path} ({op_id}) has no link from the create answer",
                    m.to_uppercase()
                )
            });
        for p in &params {
            assert!(
                link["parameters"].get(format!("path.{p}")).is_some(),
                "the link to {op_id} does not fill {{{p}}}"
            );
        }
        targets.push((path, m, link.clone()));
    }
    assert!(
        targets.len() >= 11,
        "only {} session operations",
        targets.len()
    );
    for link in links.values() {
        assert!(
            targets.iter().any(|(_, _, l)| l == link),
            "a link to {} names no session operation",
            link["operationId"]
        );
    }
    let registry = Registry::new(Arc::new(FixedNet::shipped_shape()), Limits::default());
    let app = router(AppState::new(registry, Vec::new(), "fixed".into()));
    for (path, m, link) in targets {
        let body = serde_json::json!({
            "map": {"kind": "rows", "rows": ["....", "...."]},
            "agents": [{"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 1, "col": 3}}]
        });
        let req = Request::builder()
            .method(Method::POST)
            .uri("/v1/sessions")
            .header("content-type", "application/json")
            .body(Body::from(body.to_string()))
            .unwrap();
        let res = app.clone().oneshot(req).await.unwrap();
        assert_eq!(res.status(), StatusCode::CREATED);
        let bytes = axum::body::to_bytes(res.into_body(), usize::MAX)
            .await
            .unwrap();
        let answer: Value = serde_json::from_slice(&bytes).unwrap();
        let mut uri = path.clone();
        for (name, expr) in link["parameters"].as_object().unwrap() {
            let name = name.strip_prefix("path.").expect("a path parameter");
            uri = uri.replace(&format!("{{{name}}}"), &resolve(expr, &answer));
        }
        assert!(!uri.contains('{'), "{uri}: a parameter left unfilled");
        let req = Request::builder()
            .method(Method::from_bytes(m.to_uppercase().as_bytes()).unwrap())
            .uri(&uri)
            .body(Body::empty())
            .unwrap();
        let res = app.clone().oneshot(req).await.unwrap();
        assert_ne!(
            res.status(),
            StatusCode::NOT_FOUND,
            "{} {uri}, the link {}, found nothing",
            m.to_uppercase(),
            link["operationId"]
        );
    }
}

/// Each map variant of the document is one closed object with its `kind`, as the server
/// decodes it: the `generate` one was an `allOf` of `GeneratorSpec` (no field beyond its
/// own) and `kind`, which no body satisfied, so schemathesis never made a session.
#[test]
fn every_map_variant_is_one_closed_object() {
    let doc = committed();
    let variants = doc["components"]["schemas"]["MapSource"]["oneOf"]
        .as_array()
        .expect("MapSource is a oneOf");
    let mut kinds = Vec::new();
    for v in variants {
        assert_eq!(v["type"], "object", "{v}");
        assert_eq!(v["additionalProperties"], false, "{v}");
        assert!(v["required"].as_array().unwrap().contains(&"kind".into()));
        kinds.push(
            v["properties"]["kind"]["enum"][0]
                .as_str()
                .unwrap()
                .to_string(),
        );
        if kinds.last().unwrap() == "generate" {
            for field in ["generator", "width", "height", "density", "seed"] {
                assert!(
                    v["properties"].get(field).is_some(),
                    "generate lacks {field}"
                );
            }
        }
    }
    assert_eq!(kinds, ["rows", "movingai", "generate"]);
}
