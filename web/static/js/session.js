// The signed-in session, on every page that has one (base.html loads this module): who is
// signed in, signing out, leaving for the sign-in page once the session has ended, and the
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
whenSignedOut(() => {
  if (!leaving) leave(`/signin?next=${encodeURIComponent(location.pathname + location.search)}`);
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
