// The sign-in page: sends the user name and password, then goes to the page that was asked for
// (the server has already made `data-next` a path of this site).

import { api } from "./api.js";
import { $ } from "./dom.js";

const form = $("signin-form");
$("signin").disabled = false;

function showError(message, field) {
  const error = $("signin-error");
  error.textContent = message;
  error.hidden = false;
  field.focus();
}

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const username = $("username");
  const password = $("password");
  const button = $("signin");
  $("signin-error").hidden = true;
  if (!username.value.trim()) return showError("Enter your user name.", username);
  button.disabled = true;
  try {
    await api("POST", "/session", { username: username.value.trim(), password: password.value });
    location.assign(form.dataset.next || "/");
  } catch (e) {
    password.value = "";
    button.disabled = false;
    showError(e.message, password);
  }
});
