//! GP preference learning (Chu & Ghahramani 2005) with a Laplace approximation and the expected-KL query criterion
