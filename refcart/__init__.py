"""The ``refcart`` command and the ``refcart up`` supervisor. No package imports this one."""
