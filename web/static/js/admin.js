// The accounts page: adding and removing accounts, setting passwords, adding and revoking API
// tokens. After a change the two tables are taken from a fresh copy of this page, so that the
// server's template stays the one place rows are drawn, and a new token stays on screen.

import { api } from "./api.js";
import { $ } from "./dom.js";
import { formatWallTime } from "./format.js";
import { flash } from "./notices.js";
import { signedIn } from "./session.js";
import { clearInvalid, clearOnEdit, markInvalid, reportError } from "./validation.js";

const TABLES = ["users", "tokens"];

/** Shows the tokens' times (last used, expiry: `data-ms`, Unix ms) as local times. */
function showLastUsed() {
  for (const td of document.querySelectorAll("#tokens td[data-ms]")) {
    if (td.dataset.ms === "") continue;
    const ms = Number(td.dataset.ms);
    td.textContent = formatWallTime(ms);
    td.title = new Date(ms).toLocaleString();
  }
}

async function refreshTables() {
  const res = await fetch(location.pathname, { headers: { Accept: "text/html" } });
  const page = new DOMParser().parseFromString(await res.text(), "text/html");
  const fresh = TABLES.map((id) => page.getElementById(id)?.tBodies[0]);
  // Not the accounts page (the session ended, or the account is no longer an admin): reload to see why.
  if (!res.ok || fresh.some((t) => !t)) return location.reload();
  TABLES.forEach((id, i) => $(id).tBodies[0].replaceWith(document.adoptNode(fresh[i])));
  showLastUsed();
}

/** Asks in the confirm dialog; resolves to whether the user confirmed. */
function confirmed(text, action) {
  const dialog = $("confirm-dialog");
  $("confirm-text").textContent = text;
  $("confirm-ok").textContent = action;
  dialog.returnValue = "";
  dialog.showModal();
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
  });
}

/** Opens the password dialog for `user`. */
function askPassword(user) {
  const dialog = $("passwd-dialog");
  const form = $("passwd-form");
  form.reset();
  clearInvalid(form);
  form.dataset.user = user;
  // One's own password needs the current one (a session left open must not be enough).
  $("passwd-current-row").hidden = user !== signedIn().name;
  $("passwd-title").textContent = `Set the password of ${user}`;
  dialog.showModal();
}

async function setPassword(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  const user = form.dataset.user;
  clearInvalid(form);
  try {
    const body = { password: $("passwd-value").value };
    if (!$("passwd-current-row").hidden) body.current_password = $("passwd-current").value;
    await api("PUT", `/users/${encodeURIComponent(user)}/password`, body);
    $("passwd-dialog").close();
    flash($("user-status"), `Password of ${user} set`);
    await refreshTables();
  } catch (e) {
    // Beside the field: a notice would be hidden behind the modal dialog.
    markInvalid(form, e.field === "current_password" ? "current_password" : "password", e.message);
  }
}

async function onRowAction(ev) {
  const button = ev.target.closest("button[data-action]");
  if (!button) return;
  const { action, user, token } = button.dataset;
  try {
    if (action === "passwd") return askPassword(user);
    if (action === "remove-user") {
      if (!(await confirmed(`Remove the account ${user}? Its sessions end at once.`, "Remove account"))) return;
      await api("DELETE", `/users/${encodeURIComponent(user)}`);
      flash($("user-status"), `Account ${user} removed`);
    } else if (action === "revoke-token") {
      if (!(await confirmed(`Revoke the token ${token}? Whatever uses it is refused from now on.`, "Revoke token"))) return;
      await api("DELETE", `/tokens/${encodeURIComponent(token)}`);
      flash($("token-status"), `Token ${token} revoked`);
    }
    await refreshTables();
  } catch (e) { reportError(e); }
}

async function addUser(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  clearInvalid(form);
  const body = { username: $("new-username").value.trim(), role: $("new-role").value, password: $("new-password").value };
  try {
    const u = await api("POST", "/users", body);
    form.reset();
    flash($("user-status"), `Account ${u.username} (${u.role}) added`);
    await refreshTables();
  } catch (e) { reportError(e, form); }
}

async function addToken(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  clearInvalid(form);
  try {
    const t = await api("POST", "/tokens", { name: $("new-token-name").value.trim(), role: $("new-token-role").value });
    form.reset();
    $("new-token-value").textContent = t.token;
    const copy = $("copy-token");
    copy.textContent = "Copy";
    $("new-token").hidden = false;
    copy.focus();
    flash($("token-status"), `Token ${t.name} (${t.role}) added`);
    await refreshTables();
  } catch (e) { reportError(e, form); }
}

async function copyToken(ev) {
  const button = ev.currentTarget;
  const code = $("new-token-value");
  try {
    await navigator.clipboard.writeText(code.textContent);
    button.textContent = "Copied";
  } catch {
    // No clipboard access (a plain-HTTP address other than localhost): select it for Ctrl+C.
    getSelection().selectAllChildren(code);
  }
}

for (const id of TABLES) $(id).addEventListener("click", onRowAction);
for (const [id, submit] of [["user-form", addUser], ["token-form", addToken], ["passwd-form", setPassword]]) {
  $(id).addEventListener("submit", submit);
  clearOnEdit($(id));
}
for (const b of document.querySelectorAll("dialog [data-close]")) {
  b.addEventListener("click", () => b.closest("dialog").close());
}
$("copy-token").addEventListener("click", copyToken);
showLastUsed();
