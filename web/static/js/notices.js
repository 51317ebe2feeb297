// Feedback to the user: dismissable notices, screen-reader announcements, and short
// confirmations beside a control.

import { $, setText } from "./dom.js";

const MAX_NOTICES = 5;
const FLASH_MS = 3500;

/**
 * Shows a message that stays until someone dismisses it. Repeats of the same message are counted rather than stacked.
 * Notices tagged "network" clear themselves once the link is back (see clearNotices), since they no longer apply.
 */
export function showNotice(message, kind = "error", tag = "") {
  const box = $("notices");
  for (const n of box.children) {
    if (n.dataset.message === message) {
      n.dataset.count = String(Number(n.dataset.count) + 1);
      setText(n.querySelector(".notice-count"), `×${n.dataset.count}`);
      box.prepend(n);
      return;
    }
  }
  const n = document.createElement("div");
  n.className = `notice notice-${kind}`;
  n.setAttribute("role", kind === "error" ? "alert" : "status");
  n.dataset.message = message;
  n.dataset.count = "1";
  n.dataset.tag = tag;
  const text = document.createElement("span");
  text.className = "notice-text";
  text.textContent = message;
  const count = document.createElement("span");
  count.className = "notice-count";
  const close = document.createElement("button");
  close.type = "button";
  close.className = "notice-close";
  close.textContent = "Dismiss";
  close.addEventListener("click", () => n.remove());
  n.append(text, count, close);
  box.prepend(n);
  while (box.children.length > MAX_NOTICES) box.lastElementChild.remove();
}

/** Removes the notices with this tag. */
export function clearNotices(tag) {
  for (const n of $("notices").querySelectorAll(`[data-tag="${tag}"]`)) n.remove();
}

/** Speaks a short status line through the polite live region for screen-reader users. */
export function announce(text) {
  const el = $("announce");
  el.textContent = "";
  requestAnimationFrame(() => { el.textContent = text; });
}

const flashTimers = new WeakMap();

/** Shows a short confirmation next to a control, then fades it out. */
export function flash(el, text, ok = true) {
  clearTimeout(flashTimers.get(el));
  el.textContent = text;
  el.classList.toggle("confirm-bad", !ok);
  el.classList.add("show");
  flashTimers.set(el, setTimeout(() => el.classList.remove("show"), FLASH_MS));
}
