// The signed-in session, on every page that has one (base.html loads this module): who is
// signed in, signing out, what a page does once the session has ended, and the
// first password of an account that has none yet.

import { api, whenSignedOut } from "./api.js";
import { $ } from "./dom.js";

const who = $("who");
let leaving = false;

/** Who is signed in, as the page header says: `{ name, role }`. */
export function signedIn() {
  return { name: who.dataset.user, role: who.dataset.role };
}

function leave(url) {
  leaving = true;
  location.assign(url);
}

// Signed out in another tab, expired, or the account removed: sign in again, then come back.
// The dashboard stays where it is, because its E-STOP works without a session (the server
// stops first and asks who later); a banner says so and links to the sign-in page.
whenSignedOut(() => {
  if (leaving) return;
  const signIn = `/signin?next=${encodeURIComponent(location.pathname + location.search)}`;
  if (!$("estop")) {
    leave(signIn);
    return;
  }
  if ($("session-ended")) return;
  const banner = document.createElement("div");
  banner.id = "session-ended";
  banner.className = "banner banner-warn";
  banner.setAttribute("role", "alert");
  const text = document.createElement("p");
  text.innerHTML = "<strong>Your session has ended.</strong> The E-STOP still works; sign in again to control the finger.";
  const link = document.createElement("a");
  link.href = signIn;
  link.className = "btn-primary";
  link.textContent = "Sign in again";
  banner.append(text, link);
  $("notices").before(banner);
});

$("sign-out").addEventListener("click", async (ev) => {
  const button = ev.currentTarget;
  const error = $("sign-out-error");
  button.disabled = true;
  error.hidden = true;
  try {
    await api("DELETE", "/session");
    leave("/signin");
  } catch (e) {
    // Stay: on a shared ward PC, "signed out" must not be shown while the session still stands.
    if (leaving) return;
    error.textContent = `Not signed out: ${e.message}`;
    error.hidden = false;
    button.disabled = false;
  }
});

const firstPassword = $("first-password");
firstPassword?.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const input = $("first-password-value");
  const error = $("first-password-error");
  const button = firstPassword.querySelector("button[type=submit]");
  error.hidden = true;
  button.disabled = true;
  try {
    await api("PUT", `/users/${encodeURIComponent(signedIn().name)}/password`, { password: input.value });
    location.reload();
  } catch (e) {
    error.textContent = e.message;
    error.hidden = false;
    button.disabled = false;
    input.focus();
  }
});
