"""The request guards of ``avpviz app``: one function per guard, each on Voila's classes.

Each ``guard_*`` function patches one Voila or Jupyter Server handler in this process (the
Voila child ``avpviz app`` runs), and says in its docstring what it refuses and why; the
kernel bound is a kernel manager class handed to Voila
(``VoilaConfiguration.multi_kernel_manager_class``), not a patch. :func:`install_guards`
installs them all.
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
import ipaddress
import socket
from collections.abc import Iterable, Mapping

from jupyter_server.services.kernels.kernelmanager import AsyncMappingKernelManager

from avpviz.server.launch import CULL_IDLE_S, RETRY_AFTER_S

# The admission ticket of the page request being served, read by the kernel start it causes.
_TICKET: contextvars.ContextVar[dict | None] = contextvars.ContextVar("avpviz_ticket", default=None)


# --------------------------------------------------------------------------- checks


def host_allowed(host_header: str, allowed: Iterable[str]) -> bool:
    """Whether a request's ``Host`` header names this server.

    IP addresses are always accepted (a DNS-rebinding page reaches the server
    under its own domain name, never an address); names must be ``localhost``
    or in ``allowed`` (case-insensitive).

    Parameters
    ----------
    host_header : str
        The header's value, with or without ``:port``; IPv6 in brackets.
    allowed : iterable of str
        Accepted host names.
    """
    host = host_header.strip().lower()
    if host.startswith("["):
        host = host[1:].split("]", 1)[0]
    elif host.count(":") == 1:
        host = host.rsplit(":", 1)[0]
    if not host:
        return False
    try:
        ipaddress.ip_address(host)
    except ValueError:
        names = {"localhost", *(a.lower() for a in allowed)}
        return host.rstrip(".") in names
    return True


def machine_hostnames() -> tuple[str, ...]:
    """This machine's own names (host name and fully qualified name)."""
    names = {socket.gethostname()}
    try:
        names.add(socket.getfqdn())
    except OSError:
        pass
    return tuple(sorted(n.lower() for n in names if n))


def cross_site_refused(headers: Mapping[str, str]) -> bool:
    """Whether a page request was made by another site's page, not by a person.

    Browsers label each request (``Sec-Fetch-*`` headers): a student following a
    link from a course page is a cross-site top-level navigation, and allowed;
    an image, script, frame or ``fetch`` that another site's page makes a
    visitor's browser send is refused, because each would start a kernel; so
    is one from a page on another port of this machine (``same-site``: the
    browser's "site" ignores the port). Requests without the headers (older
    browsers, scripts) are allowed.
    """
    # "same-site" is another origin too: a page on another port of localhost, or
    # another subdomain; only "same-origin" (this server's own pages) and "none" (typed,
    # bookmarked) are this server's.
    site = headers.get("Sec-Fetch-Site", "").lower()
    if site not in ("cross-site", "same-site"):
        return False
    mode = headers.get("Sec-Fetch-Mode", "").lower()
    dest = headers.get("Sec-Fetch-Dest", "").lower()
    return not (mode == "navigate" and dest in ("document", ""))


class KernelBudget:
    """The bound on the kernels one server runs, with admission of page requests.

    A page request is admitted while the kernels running, starting, or promised
    to admitted requests that have not started theirs yet, are fewer than
    ``max_kernels`` (or a preheated kernel is waiting for it). Requests admitted
    together are counted at once, so a rush of thirty cannot all pass before
    the first kernel starts.

    Parameters
    ----------
    max_kernels : int
        The bound [count].
    """

    def __init__(self, max_kernels: int):
        self.max_kernels = max_kernels
        self.starting = 0  # kernel starts under way (not yet listed by the manager)
        self.unclaimed = 0  # admitted page requests that have no kernel yet

    def in_use(self, kernel_manager) -> int:
        """Kernels counted against the bound [count]."""
        return len(kernel_manager.list_kernel_ids()) + self.starting + self.unclaimed

    def admit(self, kernel_manager, pooled: int = 0) -> dict | None:
        """An admission ticket for one page request, or None when the server is full.

        ``pooled`` preheated kernels are waiting; a request that takes one adds
        no kernel of its own (the pool's refill is bounded separately).
        """
        if pooled <= 0 and self.in_use(kernel_manager) >= self.max_kernels:
            return None
        self.unclaimed += 1
        return {"claimed": False}

    def claim(self, ticket: dict | None) -> None:
        """The ticket's request has its kernel (or gave up): stop counting the promise."""
        if ticket is not None and not ticket["claimed"]:
            ticket["claimed"] = True
            self.unclaimed -= 1

    def room(self, kernel_manager, pending: int = 0) -> int:
        """Kernels that may still be started, ``pending`` ones already promised [count]."""
        return self.max_kernels - self.in_use(kernel_manager) - pending


def server_full_page(max_kernels: int, retry_after: int = RETRY_AFTER_S) -> str:
    """The HTML answer to a page request beyond the kernel bound (no kernel started)."""
    n = int(max_kernels)
    in_use = (
        "The one session this server runs is in use."
        if n == 1
        else f"All {n} sessions this server runs at once are in use."
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1.0">
<meta http-equiv="refresh" content="{int(retry_after)}">
<title>avpviz: server full</title>
<style>body {{ font: 16px/1.5 system-ui, sans-serif; max-width: 40em; margin: 4em auto;
padding: 0 1em; }} button {{ font: inherit; padding: 4px 14px; cursor: pointer; }}</style>
</head><body><div class="avp-server-full" role="alert">
<h1>The server is full</h1>
<p>{in_use} Retry in a moment:
this page tries again by itself in {int(retry_after)} s. A session is freed when its tab
closes, or {CULL_IDLE_S // 60} minutes after its page was lost.</p>
<p><button type="button" class="avp-reload" onclick="window.location.reload()">Retry now</button></p>
</div></body></html>
"""


# --------------------------------------------------------------------------- the kernel bound


class BoundedKernelManager(AsyncMappingKernelManager):
    """Jupyter's kernel manager, with kernel starts counted against :attr:`budget`.

    Handed to Voila as ``VoilaConfiguration.multi_kernel_manager_class`` (Voila's
    preheated pool subclasses it). A start claims the admission ticket of the page
    request that caused it, and a start that fails (e.g. zmq "Address already in use"
    under a rush) is retried once.
    """

    #: Set by :func:`install_guards` before Voila starts; None: no bound.
    budget: KernelBudget | None = None

    async def start_kernel(self, *args, **kwargs):
        budget = type(self).budget
        if budget is None:
            return await super().start_kernel(*args, **kwargs)
        budget.claim(_TICKET.get())
        budget.starting += 1
        try:
            try:
                return await super().start_kernel(*args, **kwargs)
            except Exception as exc:
                if kwargs.get("kernel_id") is not None:
                    raise
                self.log.warning("avpviz: kernel start failed (%s), retrying once", exc)
                await asyncio.sleep(0.5)
                return await super().start_kernel(*args, **kwargs)
        finally:
            budget.starting -= 1


def bound_pool_refill(cls, budget: KernelBudget):
    """Make the preheated pool of Voila's kernel manager class ``cls`` wait for room.

    Voila's ``fill_if_needed`` starts kernels for the pool whatever else runs; with the
    bound reached it now looks again after :data:`RETRY_AFTER_S`.
    """
    original_fill = cls.fill_if_needed

    def fill_if_needed(self, delay=None, notebook_name=None, **kwargs):
        pool = self._pools.get(notebook_name, [])
        config = self.kernel_pools_config.get(
            notebook_name, self.kernel_pools_config.get("default", {})
        )
        wanted = config.get("pool_size", 1) - len(pool)
        pending = sum(1 for t in pool if not t.done())
        if wanted > 0 and budget.room(self, pending) < wanted:
            asyncio.get_event_loop().call_later(
                RETRY_AFTER_S,
                functools.partial(fill_if_needed, self, delay, notebook_name, **kwargs),
            )
            return None
        return original_fill(self, delay=delay, notebook_name=notebook_name, **kwargs)

    cls.fill_if_needed = fill_if_needed
    return cls


# --------------------------------------------------------------------------- guards


def guard_hosts(allowed: Iterable[str]) -> None:
    """Refuse requests whose ``Host`` names another site (DNS rebinding), on every handler."""
    from jupyter_server.base.handlers import JupyterHandler

    allowed = tuple(allowed)

    def check_host(self) -> bool:
        ok = host_allowed(self.request.host or "", allowed)
        if not ok:
            self.log.warning(
                "avpviz: refused Host %r (add it with --allow-host)", self.request.host
            )
        return ok

    JupyterHandler.check_host = check_host  # the guard, on purpose


def guard_page_requests(budget: KernelBudget) -> None:
    """Refuse cross-site sub-requests for the page, and page requests beyond the bound.

    Each page request starts a kernel: one another site's page makes a browser send
    gets 403; one beyond the bound gets the "server full" page (HTTP 503) and no kernel.
    """
    from tornado import web
    from voila.handler import VoilaHandler

    original_prepare = VoilaHandler.prepare

    async def prepare(self, *args, **kwargs):
        await original_prepare(self, *args, **kwargs)
        if self._finished or self.request.method != "GET":
            return
        if cross_site_refused(self.request.headers):
            raise web.HTTPError(403)
        km = self.kernel_manager
        pooled = sum(len(p) for p in getattr(km, "_pools", {}).values())
        ticket = budget.admit(km, pooled)
        if ticket is None:
            self.log.warning("avpviz: server full (%d kernels), page refused", budget.max_kernels)
            self.set_status(503)
            self.set_header("Retry-After", str(RETRY_AFTER_S))
            self.set_header("Content-Type", "text/html; charset=utf-8")
            self.set_header("Cache-Control", "no-store")
            self.finish(server_full_page(budget.max_kernels))
            return
        self._avpviz_ticket = ticket
        _TICKET.set(ticket)  # read by BoundedKernelManager.start_kernel, in this request's task

    original_on_finish = VoilaHandler.on_finish

    def on_finish(self):
        budget.claim(getattr(self, "_avpviz_ticket", None))
        return original_on_finish(self)

    VoilaHandler.prepare = prepare
    VoilaHandler.on_finish = on_finish


def guard_template_static_paths() -> None:
    """Answer a malformed ``/voila/templates/<t>/static/<file>`` path with 404, not 500.

    Voila unpacks the path in ``parse_url_path`` and again in ``get_absolute_path`` and
    answers any other shape with a 500 (and a traceback in the log).
    """
    from tornado import web
    from voila.static_file_handler import TemplateStaticFileHandler

    def not_found_if_malformed(call):
        @functools.wraps(call)
        def wrapper(*args):
            try:
                return call(*args)
            except (ValueError, AssertionError):
                raise web.HTTPError(404) from None

        return wrapper

    handler = TemplateStaticFileHandler
    handler.parse_url_path = not_found_if_malformed(handler.parse_url_path)
    # a classmethod, already bound to the class: kept as a static function of it
    handler.get_absolute_path = staticmethod(not_found_if_malformed(handler.get_absolute_path))


def nodelay_kernel_websockets() -> bool:
    """Send kernel messages to the browser at once: ``TCP_NODELAY`` on kernel websockets.

    Tornado leaves Nagle's algorithm on for websockets (see
    ``tornado.websocket.WebSocketHandler.set_nodelay``) and Jupyter Server does
    not turn it off. A widget update is several small messages; with Nagle each
    one after the first waits for the browser's delayed ACK (40 ms on Linux), so
    a slider -> kernel -> text round trip measured 50 ms on localhost instead of
    13 ms. Tornado's documented remedy is ``set_nodelay(True)`` once the socket
    is open, which this adds to the kernel websocket handler (Voila's subclasses
    it). Returns False when that handler is not found (other Jupyter Server).
    """
    try:
        from jupyter_server.services.kernels.websocket import KernelWebsocketHandler
    except ImportError:
        return False
    original = KernelWebsocketHandler.open
    if getattr(original, "_avpviz_nodelay", False):
        return True

    @functools.wraps(original)
    async def open(self, *args, **kwargs):
        self.set_nodelay(True)
        return await original(self, *args, **kwargs)

    open._avpviz_nodelay = True  # type: ignore[attr-defined]  # marks the patch as applied
    KernelWebsocketHandler.open = open  # the patch, on purpose
    return True


def accept_shutdown_beacon() -> bool:
    """Let a closing Voila tab shut its kernel down at once.

    Voila's page asks for its kernel's shutdown (``POST /voila/api/shutdown/<id>``)
    when the tab closes, with a beacon that carries no ``_xsrf`` token, so
    Jupyter Server refuses it (voila-dashboards/voila#1458) and each closed tab
    held its kernel (about 300 MB, and a place under the kernel bound) until
    culled. The kernel id in the URL is a random UUID only that page knows; a
    request another site's page sends is still refused. Returns False when
    Voila's handler is not found.
    """
    try:
        from tornado import web
        from voila.shutdown_kernel_handler import VoilaShutdownKernelHandler
    except ImportError:
        return False

    def check_xsrf_cookie(self):
        if self.request.headers.get("Sec-Fetch-Site", "").lower() in ("cross-site", "same-site"):
            raise web.HTTPError(403)

    VoilaShutdownKernelHandler.check_xsrf_cookie = check_xsrf_cookie
    return True


def query_socket_refused(headers: Mapping[str, str], host: str, allowed: Iterable[str]) -> bool:
    """Whether a ``/voila/query/<kernel id>`` websocket request is refused.

    That route hands a preheated kernel its page request (the query string with
    the token, the headers); only the kernel itself, a Python client on this
    machine, opens it. A browser always sends ``Origin`` on a websocket, so any
    request with one is refused, as is a ``Host`` not naming this server.
    """
    return bool(headers.get("Origin")) or not host_allowed(host, allowed)


def guard_query_socket(allowed: Iterable[str]) -> bool:
    """Check ``Host`` and refuse browsers on Voila's query websocket (:func:`query_socket_refused`).

    Voila's handler is a plain Tornado websocket, outside Jupyter Server's
    checks. Returns False when it is not found.
    """
    try:
        from tornado import web
        from voila.request_info_handler import RequestInfoSocketHandler
    except ImportError:
        return False
    allowed = tuple(allowed)
    original = RequestInfoSocketHandler.get

    async def get(self, *args, **kwargs):
        request = self.request
        if query_socket_refused(request.headers, request.host or "", allowed):
            raise web.HTTPError(403)
        return await original(self, *args, **kwargs)

    RequestInfoSocketHandler.get = get  # the guard, on purpose
    return True


def answer_logout() -> bool:
    """``GET /logout`` says "signed out" instead of a 500 (Voila ships no logout template).

    The login cookie is cleared as Jupyter Server's handler does. Returns False
    when the handler is not found.
    """
    try:
        from jupyter_server.auth.logout import LogoutHandler
    except ImportError:
        return False

    def get(self):
        self.identity_provider.clear_login_cookie(self)
        self.set_header("Content-Type", "text/html; charset=utf-8")
        self.set_header("Cache-Control", "no-store")
        self.finish(
            '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
            "<title>avpviz: signed out</title></head><body><p>Signed out. Open the "
            "address your teacher gave you (with its token) to come back.</p></body></html>"
        )

    LogoutHandler.get = get  # the fix, on purpose
    return True


def install_guards(max_kernels: int, allowed_hosts: Iterable[str]) -> KernelBudget:
    """Install every guard in this process; returns the kernel budget they share.

    The Host allow-list (with this machine's own names), the page-request guard and
    the kernel bound (:class:`BoundedKernelManager`, which Voila must be given as its
    ``multi_kernel_manager_class``), the template-path 404s, the closing tab's shutdown
    request, kernel websockets without Nagle's delay, the preheated kernels' query
    websocket refused to browsers and foreign hosts, and ``/logout`` answered.
    """
    budget = KernelBudget(max_kernels)
    BoundedKernelManager.budget = budget
    allowed = (*allowed_hosts, *machine_hostnames())
    guard_hosts(allowed)
    guard_query_socket(allowed)
    answer_logout()
    guard_page_requests(budget)
    guard_template_static_paths()
    accept_shutdown_beacon()
    nodelay_kernel_websockets()
    return budget
