// Sign-in for a server with --auth tokens: keeps the token in a cookie for this site (sent with
// every page, picture and poll), then reloads.
(function () {
  "use strict";
  const form = document.getElementById("signin");
  form.addEventListener("submit", function (e) {
    e.preventDefault();
    const token = form.elements.token.value.trim();
    if (!/^[A-Za-z0-9_]+$/.test(token)) {
      document.getElementById("signin-error").textContent = "a token is letters, digits and _";
      return;
    }
    const secure = location.protocol === "https:" ? "; Secure" : "";
    document.cookie = "hrmap_token=" + token + "; path=/; SameSite=Strict" + secure;
    location.reload();
  });
})();
