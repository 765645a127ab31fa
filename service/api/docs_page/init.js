// Swagger UI on the service's own OpenAPI document; no inline script, so the page keeps the CSP.
window.ui = SwaggerUIBundle({ url: "/openapi.json", dom_id: "#swagger-ui", deepLinking: true });
