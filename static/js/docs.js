// The API docs page at /docs: Swagger UI on the service's own OpenAPI document. A file,
// not an inline script, so the page runs under the dashboard's Content-Security-Policy.
/* global SwaggerUIBundle */
window.addEventListener("DOMContentLoaded", () => {
  window.ui = SwaggerUIBundle({
    url: "/openapi.json",
    dom_id: "#swagger-ui",
    deepLinking: true,
    // Swagger's online validator badge would call out to the internet: off on plant networks
    validatorUrl: null,
    persistAuthorization: false,
  });
});
