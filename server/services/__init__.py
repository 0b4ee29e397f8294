"""Service functions: the server's logic, called by thin routers, testable without HTTP."""
