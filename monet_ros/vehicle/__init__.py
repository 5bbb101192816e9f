"""The host<->Arduino wire protocol, the serial link and the virtual Arduino."""
